"""Interleaved lockstep wall time, logging off, per scheme: checkouts side by side (fresh process each).

    python tools/lockstep_ab.py /path/to/this,/path/to/older [ROUNDS]   # each with its own .venv
"""
import json, subprocess, sys, statistics
CHILD = r"""
import json, sys, time
from rig import runner
from rig.config import load_config
base = load_config()
runner.run(base.replace(loop={"clock": "sim", "duration": 0.05}))
out = {}
for s in json.loads(sys.argv[1]):
    cfg = base.replace(loop={"clock": "sim", "duration": 10.0}, sensing={"scheme": s})
    t0 = time.perf_counter(); r = runner.run(cfg); out[s] = time.perf_counter() - t0
    assert r.counters.ticks == 10000, r.reason
print(json.dumps(out))
"""
if len(sys.argv) < 2 or sys.argv[1] in ("-h", "--help"):
    raise SystemExit(__doc__.strip())
trees = sys.argv[1].split(",")
rounds = int(sys.argv[2]) if len(sys.argv) > 2 else 5
schemes = ["zoh", "foh", "zoh+filter", "foh+filter", "edge", "kalman"]
res = {t: {s: [] for s in schemes} for t in trees}
for r in range(rounds):
    for t in (trees if r % 2 == 0 else trees[::-1]):
        o = json.loads(subprocess.run([f"{t}/.venv/bin/python", "-c", CHILD, json.dumps(schemes)], cwd=t,
                                      capture_output=True, text=True, check=True).stdout.splitlines()[-1])
        for s, w in o.items(): res[t][s].append(w)
print("scheme | " + " | ".join(trees))
for s in schemes:
    print(s, " | ".join(f"{statistics.median(res[t][s])*1000:.0f} ms ({10/statistics.median(res[t][s]):.0f}x)" for t in trees))
