#!/usr/bin/env python3
"""Benchmarks of the rig: real-time loop timing, rig CPU per tick, logging cost, lockstep
speed, report speed and session size. Prints a table with percentiles; ``--json`` saves it.

    python tools/bench.py                       # 60 s real-time runs + the rest (~3 min)
    python tools/bench.py --duration 600        # the 10-minute real-time run
    python tools/bench.py --quick               # 5 s runs, to check the tool itself
    python tools/bench.py --fifo 50 --cpu 1     # ask for SCHED_FIFO 50 pinned to CPU 1

Targets (issue #6) are printed beside each figure; they are for this benchmark, never for
unit tests. Run it on an idle machine: anything else on the cores shows up in the tails.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rig import runner  # noqa: E402
from rig.commands.run import execute  # noqa: E402
from rig.session.writer import SessionWriter  # noqa: E402
from rig.config import load_config  # noqa: E402
from rig.sensing import SCHEMES  # noqa: E402


def pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if len(x) else float("nan")


def realtime_run(duration: float, fifo: int, cpu: int | None, session: Path | None = None) -> dict:
    """One embedded real-clock run through `rig run`'s own path, logged to ``session`` or not.

    The encoder-loss stop is relaxed (a loaded machine would end the run early); lost samples
    are counted and printed instead.
    """
    cfg = load_config().replace(loop={"clock": "real", "duration": duration, "max_missed_in_row": 1_000_000,
                                      "realtime_priority": fifo, "cpu": cpu})
    writer = SessionWriter(session, cfg, iface=None) if session is not None else None
    try:
        result = execute(cfg, None, quiet=True, sink=writer)
    finally:
        if writer is not None:
            writer.close()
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
    }


def lockstep_speed(duration: float) -> dict:
    out = {}
    for scheme in SCHEMES:
        cfg = load_config().replace(loop={"clock": "sim", "duration": duration}, sensing={"scheme": scheme})
        t0 = time.perf_counter()
        result = runner.run(cfg)
        wall = time.perf_counter() - t0
        out[scheme] = {"wall_s": wall, "x_realtime": duration / wall, "ticks": result.counters.ticks}
    return out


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
    ap.add_argument("--cpu", type=int, default=None, help="pin the loop to this CPU")
    ap.add_argument("--quick", action="store_true", help="5 s runs")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    args = ap.parse_args()
    dur = 5.0 if args.quick else args.duration
    res: dict = {"machine": machine(), "args": vars(args) | {"json": str(args.json)}}
    with tempfile.TemporaryDirectory(prefix="rig-bench-") as tmp:
        session = Path(tmp) / "bench.mcap"
        print(f"real-time run, logging off, {dur:g} s ...", file=sys.stderr)
        res["realtime"] = realtime_run(dur, args.fifo, args.cpu)
        print(f"real-time run, logging on, {dur:g} s ...", file=sys.stderr)
        res["realtime_logged"] = realtime_run(dur, args.fifo, args.cpu, session)
        res["session_mb"] = session.stat().st_size / 1e6
        print("rig report on that session ...", file=sys.stderr)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "rig.cli", "report", str(session), "-o", str(Path(tmp) / "rep")],
                       check=True, capture_output=True, cwd=ROOT)
        res["report_cli_s"] = time.perf_counter() - t0
        from rig.session.reader import load_session
        from rig.session.report import write_report
        t0 = time.perf_counter()
        write_report([load_session(session)], Path(tmp) / "rep2")
        res["report_inprocess_s"] = time.perf_counter() - t0
    print(f"lockstep runs, {args.lockstep_duration:g} s each ...", file=sys.stderr)
    res["lockstep"] = lockstep_speed(args.lockstep_duration)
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
             row(f"MCAP size, {dur:g} s session", f"{res['session_mb']:.2f} MB", "≤ 5 MB per 60 s",
                 res["session_mb"] * 60.0 / dur <= 5),
             row("rig report of that session", f"{res['report_cli_s']:.2f} s CLI wall "
                 f"({res['report_inprocess_s']:.2f} s in-process)", "≤ 1 s", res["report_cli_s"] <= 1)]
    for scheme, s in res["lockstep"].items():
        lines.append(row(f"lockstep speed, {scheme}", f"{s['x_realtime']:.0f}× ({s['wall_s']:.3f} s wall)",
                         "≥ 100×", s["x_realtime"] >= 100))
    table = "\n".join(lines)
    print(f"\nmachine: {res['machine']['cpu']} ({res['machine']['cores']} cores), Python "
          f"{res['machine']['python']}, load {res['machine']['loadavg_at_start'][0]:.2f}")
    print(f"real-time aids: {rt['realtime_aids']}; run: {rt['reason']}\n")
    print(table)
    if args.json:
        args.json.write_text(json.dumps(res, indent=2))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
