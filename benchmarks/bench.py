#!/usr/bin/env python3
"""Benchmarks of the rig: real-time loop timing, rig CPU per tick, logging cost, lockstep
speed, report speed and session size. Prints a table with percentiles; ``--json`` saves it.

    python benchmarks/bench.py                       # 60 s real-time runs + the rest (~6 min)
    python benchmarks/bench.py --duration 600        # the 10-minute real-time run
    python benchmarks/bench.py --quick               # 5 s runs, to check the tool itself
    python benchmarks/bench.py --fifo 50 --cpu 1     # ask for SCHED_FIFO 50 pinned to CPU 1
    python benchmarks/bench.py --live-cost           # only: live view + logging on vs both off (issue #14)
    python benchmarks/bench.py --live-cost --fifo 50 # the same with the loop at SCHED_FIFO 50 (CAP_SYS_NICE)
    python benchmarks/bench.py --live-cost --slice-us 0   # ... with the kernel's own time slice for the loop
    python benchmarks/bench.py --live-cost --cpu 0   # ... with the loop pinned to CPU 0 (loop.cpu)
    python benchmarks/bench.py --live-cost --cpu auto --client-cpus 1   # ... loop.cpu auto, the client
                                                # kept on CPU 1 (as if on another machine)
    python benchmarks/bench.py --sessions-only --baseline /tmp/rig-72a4433   # session-file figures only,
                                                # beside a checkout of an older commit (its own .venv)

Lockstep rows are the --lockstep-only runs: each round a fresh process (as every `rig run
--clock sim` is), every scheme on the in-process wire logging off and on, and on python-can's
virtual bus, shuffled, median of --lockstep-runs rounds; --lockstep-baseline adds an older checkout.
Targets (issues #6, #12) are printed beside each figure; they are for this benchmark, never for
unit tests. Run it on an idle machine: anything else on the cores shows up in the tails.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rig.commands.run import execute  # noqa: E402
from rig.session.writer import SessionWriter  # noqa: E402
from rig.config.load import load_config  # noqa: E402
from rig.sensing import SCHEMES  # noqa: E402


def pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if len(x) else float("nan")


def steal_ms() -> float | None:
    """The hypervisor's steal time so far, all vCPUs (/proc/stat, in clock ticks): a stall of the
    loop while it grows was the host taking the virtual CPU away, not rig."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) * 1000.0 / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def realtime_run(duration: float, fifo: int, cpu: int | str | None, session: Path | None = None,
                 slice_us: float | None = None) -> dict:
    """One embedded real-clock run through `rig run`'s own path, logged to ``session`` or not.

    The encoder-loss stop is relaxed (a loaded machine would end the run early); lost samples
    are counted and printed instead.
    """
    loop = {"clock": "real", "duration": duration, "max_missed_in_row": 1_000_000, "realtime_priority": fifo,
            "cpu": cpu}
    if slice_us is not None:
        loop["slice_us"] = slice_us
    cfg = load_config().replace(loop=loop)
    writer = SessionWriter(session, cfg, iface=None) if session is not None else None
    import resource
    steal0, use0 = steal_ms(), resource.getrusage(resource.RUSAGE_SELF)
    try:
        result = execute(cfg, None, quiet=True, sink=writer)
    finally:
        if writer is not None:
            writer.close()
    steal1, use1 = steal_ms(), resource.getrusage(resource.RUSAGE_SELF)
    rt_report = result.realtime
    rec = result.records
    late, lat, cpu_t = (rec[n][np.isfinite(rec[n])] * 1e6 for n in ("lateness", "latency", "cpu"))
    return {
        "duration_s": duration, "ticks": result.counters.ticks, "reason": result.reason,
        "realtime_aids": rt_report, "logging": session is not None,
        "jitter_us": {"p50": pct(late, 50), "p99": pct(late, 99), "p99.9": pct(late, 99.9),
                      "max": float(late.max())},
        "latency_us": {"p50": pct(lat, 50), "p99": pct(lat, 99), "p99.9": pct(lat, 99.9), "max": float(lat.max())},
        "cpu_us": {"p50": pct(cpu_t, 50), "p99": pct(cpu_t, 99), "max": float(cpu_t.max())},
        "missed_deadlines": result.counters.missed_deadlines,
        "lost_frames": result.counters.missed_samples,
        "writer_cpu_s": writer.cpu_s if writer is not None else None,
        # what may explain a stall: ticks started > 5 ms late, the host's steal time over the run,
        # the rig process's involuntary context switches (preempted) over the run
        "stalls_over_5ms": int((late > 5000.0).sum()),
        "host_steal_ms": None if steal0 is None or steal1 is None else steal1 - steal0,
        "involuntary_switches": use1.ru_nivcsw - use0.ru_nivcsw,
    }


# -- lockstep speed side by side: python-can's virtual bus vs the in-process wire, logging off/on,
#    this checkout vs an older one (--baseline), medians of interleaved runs --

_LOCKSTEP_CHILD = r"""
import json, sys, tempfile, time
from pathlib import Path
from rig import runner
from rig.config.load import load_config
from rig.commands.run import execute
from rig.session.writer import SessionWriter
plan = json.loads(sys.argv[1])
base = load_config()
out = []
with tempfile.TemporaryDirectory(prefix="rig-bench-lockstep-") as tmp:
    # warm-up: each scheme's and bus's first construction imports (the scheme's module, numpy) are start-up
    for iface, scheme in sorted({(p[0], p[1]) for p in plan}):
        runner.run(base.replace(loop={"clock": "sim", "duration": 0.05}, sensing={"scheme": scheme}),
                   None if iface == "embedded" else iface)
    for i, (iface, scheme, logged, duration) in enumerate(plan):
        cfg = base.replace(loop={"clock": "sim", "duration": duration}, sensing={"scheme": scheme})
        iface = None if iface == "embedded" else iface
        if logged:
            writer = SessionWriter(Path(tmp) / f"s{i}.mcap", cfg, iface=iface)   # its process started
            t0 = time.perf_counter()
            result = execute(cfg, iface, quiet=True, sink=writer)
            writer.close()                                             # counted until the file is closed
        else:
            t0 = time.perf_counter()
            result = runner.run(cfg, iface)
        wall = time.perf_counter() - t0
        out.append([iface or "embedded", scheme, logged, wall, result.counters.ticks])
print(json.dumps(out))
"""

def lockstep_plan(duration: float, logged_duration: float, peer_schemes: tuple[str, ...] = SCHEMES) -> list[list]:
    """Every scheme on the in-process wire, logging off (``duration``) and on (``logged_duration``,
    timed until the file is closed); every scheme on python-can's virtual bus logging off, and
    foh logged (the virtual bus is ~20× slower: the other logged rows would take minutes)."""
    plan = [["embedded", s, logged, logged_duration if logged else duration]
            for s in SCHEMES for logged in (False, True)]
    plan += [["embedded:virtual", s, False, duration] for s in peer_schemes]
    if "foh" in peer_schemes:
        plan.append(["embedded:virtual", "foh", True, logged_duration])
    return plan


def lockstep_side_by_side(duration: float, logged_duration: float, runs: int, baseline: Path | None,
                          peer_schemes: tuple[str, ...] = SCHEMES) -> dict:
    """Lockstep wall time of the :func:`lockstep_plan` runs in this checkout and (``baseline``) an
    older one: ``runs`` rounds, each a fresh process per checkout, the checkouts alternating
    round by round and the runs shuffled within a round. Medians per row."""
    import random
    pythons = {"new": (sys.executable, ROOT)}
    if baseline is not None:
        old = baseline / ".venv" / "bin" / "python"
        if not old.exists():
            raise SystemExit(f"--baseline {baseline}: no .venv/bin/python there")
        pythons["old"] = (str(old), baseline)
    plan = lockstep_plan(duration, logged_duration, peer_schemes)
    walls: dict[str, dict[str, list[float]]] = {label: {} for label in pythons}
    rng = random.Random(0)
    for r in range(runs):
        order = list(pythons) if r % 2 == 0 else list(reversed(pythons))
        for label in order:
            python, cwd = pythons[label]
            shuffled = plan[:]
            rng.shuffle(shuffled)
            print(f"lockstep round {r + 1} of {runs}: {label} ({len(plan)} runs) ...", file=sys.stderr)
            done = subprocess.run([python, "-c", _LOCKSTEP_CHILD, json.dumps(shuffled)],
                                  capture_output=True, text=True, check=True, cwd=cwd)
            durations = {(i, s, lg): d for i, s, lg, d in plan}
            for iface, scheme, logged, wall, ticks in json.loads(done.stdout.strip().splitlines()[-1]):
                d = durations[(iface, scheme, logged)]
                if ticks != round(d * 1000):
                    raise SystemExit(f"{label} {iface} {scheme}: only {ticks} ticks")
                key = f"{iface}|{scheme}|{'on' if logged else 'off'}|{d:g}"
                walls[label].setdefault(key, []).append(wall)
    order = [f"{i}|{s}|{'on' if lg else 'off'}|{d:g}" for i, s, lg, d in plan]
    med = {label: {k: float(np.median(w[k])) for k in order if k in w} for label, w in walls.items()}
    return {"runs": runs, "median_wall_s": med, "all_wall_s": walls,
            "baseline": str(baseline) if baseline else None}


def lockstep_rows(f: dict) -> list[str]:
    med = f["median_wall_s"]
    old = med.get("old")
    rows = []
    for key, wall in med["new"].items():
        iface, scheme, logging, dur_text = key.split("|")
        dur = float(dur_text)
        x = dur / wall
        before = f" (before: {dur / old[key]:.0f}×)" if old and key in old else ""
        embedded = iface == "embedded"
        target = (100 if scheme in ("zoh", "foh", "zoh+filter", "foh+filter") and logging == "off" else 80) \
            if embedded else None
        rows.append(row(f"lockstep {scheme}, {'in-process wire' if embedded else 'python-can virtual'}, "
                        f"logging {logging}" + (" (until the file is closed)" if logging == "on" else ""),
                        f"{x:.0f}× ({wall:.3f} s for {dur:g} s){before}",
                        f"≥ {target}×" if target else "(peer)", x >= target if target else None))
    return rows
def _loop_figures(result) -> dict:
    rec = result.records
    late, lat, cpu_t = (rec[n][np.isfinite(rec[n])] * 1e6 for n in ("lateness", "latency", "cpu"))
    return {"cpu_p99": pct(cpu_t, 99), "jitter_p99": pct(late, 99), "latency_p99": pct(lat, 99),
            "missed": result.counters.missed_deadlines, "ticks": result.counters.ticks, "reason": result.reason,
            "aids": result.realtime}


LIVE_KINDS = ("off", "on", "on_client_normal", "log_only")


def _idle() -> None:
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))


def _client_setup(idle: bool, cpus: set[int] | None):
    """The subscribing client's scheduling: SCHED_IDLE for the "client idle" kind; ``cpus``: its
    CPUs (--client-cpus, a diagnosis: a client on another machine takes none of this one's)."""
    if not idle and cpus is None:
        return None

    def setup() -> None:
        if cpus is not None:
            os.sched_setaffinity(0, cpus)
        if idle:
            _idle()
    return setup


def live_cost(rounds: int, duration: float, tmp: Path, fifo: int = 0, slice_us: float | None = None,
              cpu: int | str | None = None, client_cpus: set[int] | None = None) -> dict:
    """Issue #14: the loop's cost of `--live` plus logging, against both off, under normal scheduling.

    Interleaved real-clock runs of ``duration`` s, the order rotated each round: "off" (no
    logging, no live view); "on" (MCAP logging and the live view with a client subscribed to
    every channel, benchmarks/live_subscribe.py, at idle CPU priority: a Foxglove app that does not
    take the rig's CPU, e.g. on another machine); "on_client_normal" (the same client at normal
    priority on this machine: it competes with the loop for the cores). Medians over the runs of
    each kind of rig CPU per tick p99, period jitter p99 and SYNC→command p99. "log_only" (MCAP
    logging, no live view) shows what the live view adds to the writer process's CPU. ``cpu``:
    the loop pinned there (loop.cpu; ``auto`` included) in every kind of run; the writer process then
    runs on the other CPUs; the client is not pinned unless ``client_cpus`` says where it runs.
    """
    from rig.session.live import LiveOptions
    loop = {"clock": "real", "duration": duration, "max_missed_in_row": 1_000_000, "realtime_priority": fifo}
    if slice_us is not None:
        loop["slice_us"] = slice_us
    if cpu is not None:
        loop["cpu"] = cpu
    cfg = load_config().replace(loop=loop)
    runs: dict[str, list[dict]] = {k: [] for k in LIVE_KINDS}
    clients: dict[str, list[dict]] = {k: [] for k in ("on", "on_client_normal")}
    n, m = 0, len(LIVE_KINDS)
    for i in range(rounds):
        order = LIVE_KINDS[i % m:] + LIVE_KINDS[:i % m]
        for kind in order:
            n += 1
            print(f"live cost: run {n}/{m * rounds} ({kind}), {duration:g} s ...", file=sys.stderr)
            if kind == "off":
                runs["off"].append(_loop_figures(execute(cfg, None, quiet=True)))
                continue
            if kind == "log_only":
                writer = SessionWriter(tmp / f"log{n}.mcap", cfg, iface=None)
                try:
                    result = execute(cfg, None, quiet=True, sink=writer)
                finally:
                    writer.close()
                runs[kind].append(_loop_figures(result) | {"writer_cpu_s": writer.cpu_s})
                continue
            with socket.socket() as sock:
                sock.bind(("127.0.0.1", 0))
                port = sock.getsockname()[1]
            sub = subprocess.Popen([sys.executable, str(ROOT / "tools" / "live_subscribe.py"), str(port)],
                                   stdout=subprocess.PIPE, text=True,
                                   preexec_fn=_client_setup(kind == "on", client_cpus))
            writer = SessionWriter(tmp / f"live{n}.mcap", cfg, iface=None, live=LiveOptions(port=port, wait=120.0))
            try:
                result = execute(cfg, None, quiet=True, sink=writer)
            finally:
                writer.close()
            out, _ = sub.communicate(timeout=300)
            clients[kind].append(json.loads(out) | {"rig_ticks": result.counters.ticks})
            runs[kind].append(_loop_figures(result) | {"writer_cpu_s": writer.cpu_s})
    med = {kind: {k: float(np.median([r[k] for r in rs])) for k in ("cpu_p99", "jitter_p99", "latency_p99")}
           for kind, rs in runs.items()}
    return {"rounds": rounds, "duration_s": duration, "runs": runs, "median": med, "clients": clients,
            "delta": {kind: {k: med[kind][k] - med["off"][k] for k in med["off"]} for kind in LIVE_KINDS[1:]},
            "writer_cpu_per_s": {kind: float(np.median([r["writer_cpu_s"] / max(r["ticks"], 1) * 1000
                                                         for r in runs[kind]]))
                                 for kind in ("on", "on_client_normal", "log_only")}}


def live_cost_table(lc: dict) -> str:
    off = lc["median"]["off"]
    lines = ["| figure (median of runs) | both off | live + logging on, client idle | on − off | "
             "live + logging on, client normal priority | on − off | target |", "|---|---|---|---|---|---|---|"]
    for key, name, target in (("cpu_p99", "rig CPU per tick p99", 5.0), ("jitter_p99", "period jitter p99", 10.0),
                              ("latency_p99", "SYNC→command p99", 10.0)):
        cells = []
        for kind in ("on", "on_client_normal"):
            d = lc["delta"][kind][key]
            cells += [f"{lc['median'][kind][key]:.1f} µs", f"{d:+.1f} µs {'ok' if d <= target else 'MISSED'}"]
        lines.append(f"| {name} | {off[key]:.1f} µs | {' | '.join(cells)} | ≤ +{target:g} µs |")
    w = lc["writer_cpu_per_s"]
    lines.append(f"| writer process CPU per second of run (logging only: {w['log_only'] * 1e3:.0f} ms/s) | | "
                 f"{w['on'] * 1e3:.0f} ms/s | | {w['on_client_normal'] * 1e3:.0f} ms/s | | |")
    done = {k: sum(r["reason"] == "completed" for r in lc["runs"][k]) for k in LIVE_KINDS}
    lines.append(f"| runs completed (the rest stopped early, e.g. the amplifier's master watchdog) | "
                 f"{done['off']}/{len(lc['runs']['off'])} | {done['on']}/{len(lc['runs']['on'])} | | "
                 f"{done['on_client_normal']}/{len(lc['runs']['on_client_normal'])} | | all |")
    lines.append(f"| median of each kind's p99s in µs: logging only, no live view | "
                 f"CPU {lc['median']['log_only']['cpu_p99']:.1f}, jitter {lc['median']['log_only']['jitter_p99']:.1f}, "
                 f"SYNC→cmd {lc['median']['log_only']['latency_p99']:.1f} | | | | | |")
    miss = {k: ", ".join(str(r["missed"]) for r in lc["runs"][k]) for k in LIVE_KINDS[:3]}
    lines.append(f"| missed deadlines, each run | {miss['off']} | {miss['on']} | | {miss['on_client_normal']} | | |")
    every = {k: all(c["contiguous"] and c["ticks"] == c["rig_ticks"] for c in lc["clients"][k]) for k in lc["clients"]}
    lines.append(f"| client got every tick's state | | {'yes' if every['on'] else 'NO'} | | "
                 f"{'yes' if every['on_client_normal'] else 'NO'} | | |")
    rate = {k: (min(c["min_messages_per_s"] for c in lc["clients"][k]), min(c["min_ticks_per_s"] for c in lc["clients"][k]),
                min(c["mean_messages_per_s"] for c in lc["clients"][k])) for k in lc["clients"]}
    lines.append(f"| /live/state: fewest in any whole second of the schedule (by tick); lowest run mean (by log time) | | {rate['on'][0]} msgs, "
                 f"{rate['on'][1]} ticks; {rate['on'][2]:.2f} msgs/s | | {rate['on_client_normal'][0]} msgs, "
                 f"{rate['on_client_normal'][1]} ticks; {rate['on_client_normal'][2]:.2f} msgs/s | | ≥ 25 msgs, 1000 ticks |")
    return "\n".join(lines)


# -- session files: size and read speed beside python-can's BLF of the same frames --

_LOGREADER = ("import can, sys, time\n"
              "t = time.perf_counter(); n = 0\n"
              "with can.LogReader(sys.argv[1]) as r:\n"
              "    for m in r: n += 1\n"
              "print(time.perf_counter() - t, n)")
_LOAD = ("import sys, time\n"
         "from rig.session.reader import load_session\n"
         "t = time.perf_counter()\n"
         "s = load_session(sys.argv[1])\n"
         "print(time.perf_counter() - t, s.n)")     # the loading, not the imports (the report has them anyway)


def _timed(python: str, script: str, path: Path, cwd: Path) -> tuple[float, int]:
    out = subprocess.run([python, "-c", script, str(path)], capture_output=True, text=True, check=True, cwd=cwd)
    secs, n = out.stdout.split()
    return float(secs), int(n)


def _frame_bytes(path: Path) -> int:
    """Bytes of the frame chunks of a format-2 session (what the frames cost in the file)."""
    from rig.session import schema as S
    from rig.session.mcapfile import scan
    sc = scan(str(path))
    frame_channels = {c for c, ch in sc.channels.items() if ch.topic in S.FRAME_TOPICS}
    return sum(length for (off, length, *_), b in zip(sc.chunk_offsets, sc.blocks) if b.first_channel in frame_channels)


def session_file_figures(duration: float, baseline: Path | None, runs: int) -> dict:
    """A lockstep foh session recorded by this checkout (and by ``baseline``'s), the BLF of the
    same frames (python-can's BLFWriter, default compression), and the median of ``runs``
    interleaved reads of each: can.LogReader over every file, load_session over each session."""
    import can
    here = sys.executable
    old = None
    if baseline is not None:
        old = str(baseline / ".venv" / "bin" / "python")
        if not Path(old).exists():
            raise SystemExit(f"--baseline {baseline}: no .venv/bin/python there (python3 -m venv .venv && "
                             f".venv/bin/pip install -e . in that checkout)")
    out: dict = {"duration_s": duration, "runs": runs}
    with tempfile.TemporaryDirectory(prefix="rig-bench-sessions-") as tmp:
        t = Path(tmp)
        files = {"new": t / "new.mcap"}
        if old:
            files["old"] = t / "old.mcap"
        for label, path in files.items():
            print(f"recording a {duration:g} s lockstep foh session ({label}) ...", file=sys.stderr)
            subprocess.run([here if label == "new" else old, "-m", "rig.cli", "run", "--clock", "sim", "--duration",
                            str(duration), "--sensing", "foh", "--quiet", "--out", str(path)], check=True,
                           capture_output=True, cwd=baseline if label == "old" else ROOT)
        blf = t / "same_frames.blf"
        with can.LogReader(str(files["new"])) as r, can.BLFWriter(str(blf)) as w:
            n_frames = 0
            for m in r:
                w.on_message_received(m)
                n_frames += 1
        out["frames"] = n_frames
        out["size"] = {k: p.stat().st_size for k, p in files.items()} | {"blf": blf.stat().st_size}
        out["frame_bytes_new"] = _frame_bytes(files["new"])
        reads: dict[str, list[float]] = {}
        loads: dict[str, list[float]] = {}
        for i in range(runs):
            print(f"reads, round {i + 1} of {runs} ...", file=sys.stderr)
            for label, path in list(files.items()) + [("blf", blf)]:
                python = old if label == "old" else here
                secs, n = _timed(python, _LOGREADER, path, baseline if label == "old" else ROOT)
                assert n == n_frames, (label, n, n_frames)
                reads.setdefault(label, []).append(secs)
            for label, path in files.items():
                python = old if label == "old" else here
                secs, _ = _timed(python, _LOAD, path, baseline if label == "old" else ROOT)
                loads.setdefault(label, []).append(secs)
        out["logreader_s"] = {k: float(np.median(v)) for k, v in reads.items()}
        out["load_s"] = {k: float(np.median(v)) for k, v in loads.items()}
        out["logreader_all_s"], out["load_all_s"] = reads, loads
    return out


def session_rows(f: dict) -> list[str]:
    mb = {k: v / 1e6 for k, v in f["size"].items()}
    per = 60.0 / f["duration_s"]
    fb = f["frame_bytes_new"]
    r, ld = f["logreader_s"], f["load_s"]
    old = "old" in mb
    rows = [row(f"session file, {f['duration_s']:g} s lockstep foh ({f['frames']} frames)",
                f"{mb['new']:.2f} MB" + (f" (before: {mb['old']:.2f} MB)" if old else ""),
                "≤ 6 MB per 60 s, every channel", mb["new"] * per <= 6.0),
            row("frames in it vs python-can BLF of the same frames",
                f"{fb / 1e6:.2f} MB vs {mb['blf']:.2f} MB ({fb / f['size']['blf']:.2f}×; "
                f"{fb / f['frames']:.1f} vs {f['size']['blf'] / f['frames']:.1f} B/frame)",
                "≤ 1.2 × BLF", fb <= 1.2 * f["size"]["blf"]),
            row(f"can.LogReader over it vs over the BLF (median of {f['runs']})",
                f"{r['new']:.3f} s vs {r['blf']:.3f} s" + (f" (before: {r['old']:.3f} s)" if old else ""),
                "≤ BLF", r["new"] <= r["blf"]),
            row(f"load_session (ticks, events; imports not counted) (median of {f['runs']})",
                f"{ld['new']:.3f} s" + (f" (before: {ld['old']:.3f} s)" if old else ""),
                "a small fraction of 1 s", None)]
    return rows


def machine() -> dict:
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {"python": platform.python_version(), "platform": platform.platform(), "cpu": cpu,
            "cores": os.cpu_count(), "loadavg_at_start": load}


def row(name: str, value: str, target: str, ok: bool | None) -> str:
    mark = "" if ok is None else ("ok" if ok else "MISSED")
    return f"| {name} | {value} | {target} | {mark} |"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, metavar="S", help="real-time run length, s (default 60)")
    ap.add_argument("--lockstep-duration", type=float, default=10.0, metavar="S",
                    help="simulated seconds per lockstep speed run, one per sensing scheme (default 10)")
    ap.add_argument("--fifo", type=int, default=0, help="SCHED_FIFO priority to ask for (0: none)")
    ap.add_argument("--client-cpus", type=lambda v: {int(c) for c in v.split(",")}, default=None,
                    help="--live-cost: run the subscribing client on these CPUs (comma-separated; a "
                         "diagnosis: a client on another machine takes none of the loop's CPU)")
    ap.add_argument("--cpu", type=lambda v: v if v == "auto" else int(v), default=None,
                    help="pin the loop to this CPU, or auto (loop.cpu: the CPU with the fewest device IRQs, "
                         "the writer process kept off it)")
    ap.add_argument("--slice-us", type=float, default=None, metavar="US",
                    help="the loop's EEVDF time slice for the real-time runs (loop.slice_us; 0: the kernel's)")
    ap.add_argument("--quick", action="store_true", help="5 s runs")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    ap.add_argument("--lockstep-only", action="store_true",
                    help="only the lockstep speed rows (virtual bus vs in-process wire, logging off/on)")
    ap.add_argument("--lockstep-runs", type=int, default=5, help="interleaved lockstep rounds (median)")
    ap.add_argument("--lockstep-logged-duration", type=float, default=60.0,
                    help="lockstep runs with logging on, s (the writer's start and close are fixed costs)")
    ap.add_argument("--lockstep-peer-schemes", default=",".join(SCHEMES), metavar="S1,S2",
                    help="schemes also run on python-can's virtual bus (the slow peer)")
    ap.add_argument("--lockstep-baseline", type=Path, default=None, metavar="CHECKOUT",
                    help="an older checkout (with its own .venv) whose lockstep speed is measured beside")
    ap.add_argument("--live-cost", action="store_true",
                    help="only the live-view cost: interleaved real-time runs, live + logging on vs both off")
    ap.add_argument("--rounds", type=int, default=5, help="--live-cost: rounds of (off, on, on with a "
                                                             "normal-priority client) runs")
    ap.add_argument("--sessions-only", action="store_true", help="only the session-file figures")
    ap.add_argument("--session-duration", type=float, default=60.0, help="lockstep session for the file figures, s")
    ap.add_argument("--baseline", type=Path, default=None, metavar="CHECKOUT",
                    help="an older checkout (with its own .venv) to measure beside this one")
    ap.add_argument("--runs", type=int, default=5, help="interleaved read runs (median)")
    args = ap.parse_args()
    if args.lockstep_only:
        return lockstep_main(args)
    if args.live_cost:
        return live_cost_main(args)
    if args.sessions_only:
        res = {"machine": machine(), "sessions": session_file_figures(args.session_duration, args.baseline, args.runs)}
        print(f"\nmachine: {res['machine']['cpu']} ({res['machine']['cores']} cores), Python "
              f"{res['machine']['python']}, load {res['machine']['loadavg_at_start'][0]:.2f}\n")
        print("\n".join(["| figure | measured | target | |", "|---|---|---|---|"] + session_rows(res["sessions"])))
        if args.json:
            args.json.write_text(json.dumps(res, indent=2, default=str))
        return 0
    dur = 5.0 if args.quick else args.duration
    res: dict = {"machine": machine(), "args": vars(args) | {"json": str(args.json)}}
    with tempfile.TemporaryDirectory(prefix="rig-bench-") as tmp:
        session = Path(tmp) / "bench.mcap"
        print(f"real-time run, logging off, {dur:g} s ...", file=sys.stderr)
        res["realtime"] = realtime_run(dur, args.fifo, args.cpu, slice_us=args.slice_us)
        print(f"real-time run, logging on, {dur:g} s ...", file=sys.stderr)
        res["realtime_logged"] = realtime_run(dur, args.fifo, args.cpu, session, args.slice_us)
        res["session_mb"] = session.stat().st_size / 1e6
        print("rig report on that session (median of 5) ...", file=sys.stderr)
        walls = []
        for i in range(5):                  # issue #12: the median of 5 (the first also warms the file cache)
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "rig.cli", "report", str(session), "-o", str(Path(tmp) / f"rep{i}")],
                           check=True, capture_output=True, cwd=ROOT)
            walls.append(time.perf_counter() - t0)
        res["report_cli_s"] = float(np.median(walls))
        res["report_cli_all_s"] = walls
        from rig.session.reader import load_session
        from rig.session.report import write_report
        t0 = time.perf_counter()
        write_report([load_session(session)], Path(tmp) / "rep2")
        res["report_inprocess_s"] = time.perf_counter() - t0
    # lockstep: fresh processes, as a `rig run --clock sim` is one (the same runs as --lockstep-only)
    runs, logged = (1, 10.0) if args.quick else (args.lockstep_runs, args.lockstep_logged_duration)
    res["lockstep_side_by_side"] = lockstep_side_by_side(args.lockstep_duration, logged, runs,
                                                         args.lockstep_baseline,
                                                         tuple(args.lockstep_peer_schemes.split(",")))
    res["sessions"] = session_file_figures(args.session_duration, args.baseline, args.runs)
    rt, rtl = res["realtime"], res["realtime_logged"]
    j, l, c = rt["jitter_us"], rt["latency_us"], rt["cpu_us"]
    lines = ["| figure | measured | target | |", "|---|---|---|---|",
             row("period jitter p50 / p99 / p99.9 / max",
                 f"{j['p50']:.1f} / {j['p99']:.1f} / {j['p99.9']:.1f} / {j['max']:.1f} µs",
                 "p99 ≤ 50, p99.9 ≤ 200, max ≤ 1000 µs",
                 j["p99"] <= 50 and j["p99.9"] <= 200 and j["max"] <= 1000),
             row("missed deadlines", f"{rt['missed_deadlines']} of {rt['ticks']}", "0", rt["missed_deadlines"] == 0),
             row("SYNC→command p50 / p99 / max", f"{l['p50']:.1f} / {l['p99']:.1f} / {l['max']:.1f} µs",
                 "p99 ≤ 150 µs", l["p99"] <= 150),
             row("rig CPU per tick p50 / p99", f"{c['p50']:.1f} / {c['p99']:.1f} µs", "p50 ≤ 30 µs", c["p50"] <= 30),
             row("logging cost: rig CPU p99 on − off",
                 f"{rtl['cpu_us']['p99'] - c['p99']:+.1f} µs ({rtl['cpu_us']['p99']:.1f} vs {c['p99']:.1f})",
                 "≤ 5 µs", rtl["cpu_us"]["p99"] - c["p99"] <= 5),
             row("logging on: jitter p99 / SYNC→cmd p99 / missed",
                 f"{rtl['jitter_us']['p99']:.1f} / {rtl['latency_us']['p99']:.1f} µs / {rtl['missed_deadlines']}",
                 "(compare the logging-off rows)", None),
             # per 60 s of what was logged: a run the watchdog stopped early logged fewer ticks
             row(f"MCAP size, real-time session of {rtl['ticks'] * 1e-3:g} s",
                 f"{res['session_mb']:.2f} MB ({res['session_mb'] * 60.0 / max(rtl['ticks'] * 1e-3, 1e-9):.2f} MB "
                 f"per 60 s; writer CPU {rtl['writer_cpu_s']:.2f} s)", "≤ 5 MB per 60 s",
                 res["session_mb"] * 60.0 / max(rtl["ticks"] * 1e-3, 1e-9) <= 5),
             row("rig report of that session", f"{res['report_cli_s']:.2f} s CLI wall, median of 5 "
                 f"({res['report_inprocess_s']:.2f} s in-process)", "≤ 1 s", res["report_cli_s"] <= 1)]
    lines += lockstep_rows(res["lockstep_side_by_side"])
    lines += session_rows(res["sessions"])
    table = "\n".join(lines)
    print(f"\nmachine: {res['machine']['cpu']} ({res['machine']['cores']} cores), Python "
          f"{res['machine']['python']}, load {res['machine']['loadavg_at_start'][0]:.2f}")
    print(f"real-time aids: {rt['realtime_aids']}; run: {rt['reason']}")
    for label, r in (("logging off", rt), ("logging on", rtl)):
        steal = "n/a" if r["host_steal_ms"] is None else f"{r['host_steal_ms']:.0f} ms"
        print(f"real-time run, {label}: {r['ticks']} ticks ({r['reason']}); ticks > 5 ms late: "
              f"{r['stalls_over_5ms']}; host steal time during it: {steal}; involuntary context switches: "
              f"{r['involuntary_switches']}")
    print()
    print(table)
    if args.json:
        args.json.write_text(json.dumps(res, indent=2, default=str))
        print(f"\nwrote {args.json}")
    return 0


def lockstep_main(args: argparse.Namespace) -> int:
    res = {"machine": machine(), "lockstep_side_by_side": lockstep_side_by_side(
        args.lockstep_duration, args.lockstep_logged_duration, args.lockstep_runs, args.lockstep_baseline,
        tuple(args.lockstep_peer_schemes.split(",")))}
    if args.json:
        args.json.write_text(json.dumps(res, indent=2, default=str))
    m = res["machine"]
    print(f"\nmachine: {m['cpu']} ({m['cores']} cores), Python {m['python']}, load {m['loadavg_at_start'][0]:.2f}")
    print("\n".join(["| figure | measured | target | |", "|---|---|---|---|"]
                    + lockstep_rows(res["lockstep_side_by_side"])))
    return 0


def live_cost_main(args: argparse.Namespace) -> int:
    dur = 5.0 if args.quick else min(args.duration, 20.0) if args.duration == 60.0 else args.duration
    res: dict = {"machine": machine(), "args": vars(args) | {"json": str(args.json)}}
    with tempfile.TemporaryDirectory(prefix="rig-bench-live-") as tmp:
        res["live_cost"] = live_cost(args.rounds, dur, Path(tmp), args.fifo, args.slice_us, args.cpu,
                                     args.client_cpus)
    print(f"\nmachine: {res['machine']['cpu']} ({res['machine']['cores']} cores), Python "
          f"{res['machine']['python']}, load {res['machine']['loadavg_at_start'][0]:.2f}; "
          f"{args.rounds} rounds of {dur:g} s real-time runs, "
          f"{f'SCHED_FIFO {args.fifo} asked for the loop' if args.fifo else 'normal scheduling'}"
          f"{f', the loop pinned to CPU {args.cpu}' if args.cpu is not None else ''}"
          f"{f', the client on CPUs {sorted(args.client_cpus)}' if args.client_cpus else ''}; load at the end "
          f"{os.getloadavg()[0]:.2f}\n")
    print(f"real-time aids granted (first run): {res['live_cost']['runs']['off'][0]['aids']}\n")
    print(live_cost_table(res["live_cost"]))
    if args.json:
        args.json.write_text(json.dumps(res, indent=2, default=str))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
