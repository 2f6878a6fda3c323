"""Interleaved lockstep wall time per scheme: checkouts side by side (fresh process each).

    python benchmarks/lockstep_ab.py /path/to/this,/path/to/older [ROUNDS]            # logging off, 10 s
    python benchmarks/lockstep_ab.py /path/to/this,/path/to/older [ROUNDS] --logged 60  # foh, logged, 60 s

Each checkout runs with its own .venv. Logging off: runner.run of a 10 s run per scheme, after a
0.05 s warm-up run of the same scheme (one-time imports are not lockstep speed).
``--logged S``: an S-second foh run into a SessionWriter (rig.commands.run.execute, as `rig run
--out`), timed from the writer's creation being done until the file is closed. Also prints the
CPU seconds of the rig process (time.process_time, less sensitive to a loaded machine).
"""
import json, subprocess, sys, statistics
CHILD = r"""
import json, sys, time
from rig import runner
from rig.config.load import load_config
base = load_config()
runner.run(base.replace(loop={"clock": "sim", "duration": 0.05}))
out = {}
for s in json.loads(sys.argv[1]):
    # a warm-up run of the scheme first: what its first construction imports (its module, numpy
    # for the filter and Kalman designs) is start-up, not lockstep speed
    runner.run(base.replace(loop={"clock": "sim", "duration": 0.05}, sensing={"scheme": s}))
    cfg = base.replace(loop={"clock": "sim", "duration": 10.0}, sensing={"scheme": s})
    c0 = time.process_time(); t0 = time.perf_counter(); r = runner.run(cfg)
    out[s] = (time.perf_counter() - t0, time.process_time() - c0)
    assert r.counters.ticks == 10000, r.reason
print(json.dumps(out))
"""
LOGGED = r"""
import json, sys, tempfile, time
from pathlib import Path
from rig import runner
from rig.config.load import load_config
from rig.commands.run import execute
from rig.session.writer import SessionWriter
base = load_config()
runner.run(base.replace(loop={"clock": "sim", "duration": 0.05}))
d = float(sys.argv[2])
with tempfile.TemporaryDirectory() as tmp:
    cfg = base.replace(loop={"clock": "sim", "duration": d}, sensing={"scheme": "foh"})
    writer = SessionWriter(Path(tmp) / "s.mcap", cfg)
    c0 = time.process_time(); t0 = time.perf_counter()
    result = execute(cfg, None, quiet=True, sink=writer)
    writer.close()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    assert result.counters.ticks == round(d * 1000) and writer.error is None, (result.reason, writer.error)
print(json.dumps({"foh logged": (wall, cpu)}))
"""
args = sys.argv[1:]
if not args or args[0] in ("-h", "--help"):
    raise SystemExit(__doc__.strip())
logged = None
if "--logged" in args:
    i = args.index("--logged")
    logged = float(args[i + 1])
    del args[i:i + 2]
trees = args[0].split(",")
rounds = int(args[1]) if len(args) > 1 else 5
schemes = ["foh logged"] if logged else ["zoh", "foh", "zoh+filter", "foh+filter", "edge", "kalman"]
span = logged or 10.0
res = {t: {s: [] for s in schemes} for t in trees}
cpu = {t: {s: [] for s in schemes} for t in trees}
for r in range(rounds):
    for t in (trees if r % 2 == 0 else trees[::-1]):
        argv = ["-c", LOGGED, "foh", str(logged)] if logged else ["-c", CHILD, json.dumps(schemes)]
        o = json.loads(subprocess.run([f"{t}/.venv/bin/python", *argv], cwd=t, capture_output=True, text=True,
                                      check=True).stdout.splitlines()[-1])
        for s, (w, c) in o.items():
            res[t][s].append(w)
            cpu[t][s].append(c)
print("scheme | " + " | ".join(trees) + "   (median wall, real-time factor; median CPU s)")
for s in schemes:
    print(s, " | ".join(f"{statistics.median(res[t][s])*1000:.0f} ms ({span/statistics.median(res[t][s]):.0f}x; "
                        f"cpu {statistics.median(cpu[t][s])*1000:.0f} ms)" for t in trees))
