"""Session logging figures: file size and write rate of a session, the loop's timing with
logging on and off, the hot-path cost of the sink calls, and the time to report a session.

    python tools/session_figures.py                 # 60 s real-clock sessions, off/on once
    python tools/session_figures.py --duration 20 --repeat 3

Real-clock timing depends on the machine's load (the load average is printed with the
figures); runs alternate off/on so a load change hits both alike. Not a test: it prints.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from rig.commands.run import execute  # noqa: E402
from rig.config import load_config  # noqa: E402
from rig.session.reader import load_session  # noqa: E402
from rig.session.writer import SessionWriter  # noqa: E402
from rig.sink import NullSink  # noqa: E402


def timing(result) -> dict[str, float]:
    rec = result.records
    late, lat = rec["lateness"] * 1e6, rec["latency"] * 1e6
    late, lat = late[np.isfinite(late)], lat[np.isfinite(lat)]
    p = np.percentile
    return {"late50": p(late, 50), "late99": p(late, 99), "late999": p(late, 99.9), "latemax": late.max(),
            "lat50": p(lat, 50), "lat99": p(lat, 99), "lat999": p(lat, 99.9), "latmax": lat.max(),
            "missed": result.counters.missed_deadlines, "lost": result.counters.missed_samples,
            "ticks": result.counters.ticks}


def one_run(duration: float, log: bool, path: Path) -> tuple[dict, SessionWriter | None, object]:
    cfg = load_config().replace(loop={"clock": "real", "duration": duration})
    writer = SessionWriter(path, cfg, overrides={"loop": {"clock": "real", "duration": duration}}) if log else None
    try:
        result = execute(cfg, None, quiet=True, sink=writer)
    finally:
        if writer is not None:
            writer.close()
    return timing(result), writer, result


def line(label: str, t: dict) -> str:
    return (f"{label:<12} ticks {t['ticks']:>6}  missed deadlines {t['missed']:>5} ({t['missed'] / t['ticks'] * 100:5.2f} %)"
            f"  lost {t['lost']:>4}  | lateness p50/p99/p99.9/max {t['late50']:6.0f} {t['late99']:7.0f} "
            f"{t['late999']:7.0f} {t['latemax']:7.0f} µs | SYNC→command p50/p99/p99.9/max {t['lat50']:5.0f} "
            f"{t['lat99']:6.0f} {t['lat999']:6.0f} {t['latmax']:6.0f} µs")


def hot_path_cost(n: int = 200_000) -> tuple[float, float, float]:
    """ns per frame() call: NullSink vs SessionWriter, and per tick(): the enqueue alone (the writer
    thread is kept asleep meanwhile, or its draining would be timed too)."""
    cfg = load_config().replace(loop={"clock": "sim", "duration": 1.0})
    msg = can.Message(arbitration_id=0x220, is_extended_id=False, data=bytearray(4))
    null = NullSink()
    with tempfile.TemporaryDirectory() as d:
        w = SessionWriter(Path(d) / "hot.mcap", cfg, poll=3600.0)
        try:
            res = []
            for sink in (null, w):
                f = sink.frame
                t0 = time.perf_counter_ns()
                for _ in range(n):
                    f(msg, True)
                res.append((time.perf_counter_ns() - t0) / n)
            t0 = time.perf_counter_ns()
            for k in range(n):
                w.tick(k)
            res.append((time.perf_counter_ns() - t0) / n)
        finally:
            w.close()
    return res[0], res[1], res[2]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=1, help="off/on pairs")
    ap.add_argument("--keep", type=Path, default=None, help="keep the last logged session here")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start")
    tmp = Path(tempfile.mkdtemp(prefix="session-figures-"))
    offs, ons = [], []
    last = None
    for i in range(args.repeat):
        for log in ((False, True) if i % 2 == 0 else (True, False)):
            t, w, result = one_run(args.duration, log, tmp / f"s{i}.mcap")
            (ons if log else offs).append(t)
            print(line(f"logging {'on' if log else 'off'}", t) + f"  [{result.reason}]", flush=True)
            if w is not None:
                last = w
    print(f"load average {os.getloadavg()[0]:.2f} after the runs")
    for label, runs in (("off (median)", offs), ("on (median)", ons)):
        if len(runs) > 1:
            print(line(label, {k: statistics.median(r[k] for r in runs) for k in runs[0]}))
    assert last is not None
    size = last.path.stat().st_size
    msgs = last.frames_written + last._rows + last.events_written
    s_dur = args.duration
    print(f"session file: {size / 1e6:.2f} MB for {s_dur:g} s ({size / s_dur / 1e3:.0f} kB/s written), "
          f"{msgs} messages ({msgs / s_dur:.0f}/s: {last.frames_written} frames, {last._rows} ticks); "
          f"{size / msgs:.1f} bytes/message after zstd")
    print(f"writer thread: {last.cpu_s:.2f} s CPU for {s_dur:g} s ({last.cpu_s / s_dur * 100:.1f} % of a core, "
          f"{msgs / max(last.cpu_s, 1e-9):.0f} messages per CPU-second), max backlog {last.max_backlog} items, "
          f"dropped {last.dropped}")
    null_ns, frame_ns, tick_ns = hot_path_cost()
    print(f"hot path: sink.frame() {frame_ns:.0f} ns per call (NullSink {null_ns:.0f} ns), sink.tick() {tick_ns:.0f} ns")
    t0 = time.perf_counter()
    s = load_session(last.path)
    t_load = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = tmp / "report"
    subprocess.run([sys.executable, "-m", "rig.cli", "report", str(last.path), "-o", str(out)], check=True,
                   cwd=REPO, stdout=subprocess.DEVNULL)
    t_report = time.perf_counter() - t0
    t0 = time.perf_counter()
    load_session(last.path, frames=True)
    t_frames = time.perf_counter() - t0
    print(f"report: `rig report` of the {s_dur:g} s session {t_report:.2f} s wall (process start, load "
          f"{t_load:.2f} s for {s.n} ticks, figures); loading its {last.frames_written} frames too: {t_frames:.2f} s")
    if args.keep:
        args.keep.parent.mkdir(parents=True, exist_ok=True)
        last.path.replace(args.keep)
        print(f"kept {args.keep}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
