"""Session logging figures: file size and write rate of a session, the loop's timing with
logging on and off, the hot-path cost of the sink calls, and the time to report a session.

    python benchmarks/session_figures.py                 # 60 s real-clock sessions, off/on once
    python benchmarks/session_figures.py --duration 5 --repeat 10 --file-duration 60

Real-clock timing depends on the machine's load (the load average is printed with the
figures); runs alternate off/on so a load change hits both alike. Not a test: it prints.
"""
from __future__ import annotations

import argparse
import dataclasses
import io
import math
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import can
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from rig.commands.run import execute  # noqa: E402
from rig.config.load import load_config  # noqa: E402
from rig.session.reader import SessionError, load_session  # noqa: E402
from rig.session import schema as S  # noqa: E402
from rig.session.writer import SessionWriter  # noqa: E402
from rig.control.sink import NullSink  # noqa: E402


def timing(result) -> dict[str, float]:
    rec = result.records
    late, lat = rec["lateness"] * 1e6, rec["latency"] * 1e6
    late, lat = late[np.isfinite(late)], lat[np.isfinite(lat)]
    p = np.percentile
    return {"late50": p(late, 50), "late99": p(late, 99), "late999": p(late, 99.9), "latemax": late.max(),
            "lat50": p(lat, 50), "lat99": p(lat, 99), "lat999": p(lat, 99.9), "latmax": lat.max(),
            "missed": result.counters.missed_deadlines, "lost": result.counters.missed_samples,
            "ticks": result.counters.ticks}


class CrashProbe(threading.Thread):
    """Every ``every`` s, what a crash would leave: the file's bytes on disk then, read with the
    tear-tolerant scan, against the ticks the loop had completed at that moment."""

    def __init__(self, writer: SessionWriter, period: float, every: float = 0.7) -> None:
        super().__init__(daemon=True)
        self.writer, self.period, self.every = writer, period, every
        self.lost_s: list[float] = []
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.wait(self.every):
            k = self.writer.ticks_seen
            data = self.writer.path.read_bytes()
            with tempfile.NamedTemporaryFile(suffix=".mcap") as f:     # what a crash would leave, read as then
                f.write(data)
                f.flush()
                try:
                    s = load_session(f.name)
                except SessionError:
                    continue
            if k > 0 and not s.complete:
                self.lost_s.append((k - s.n) * self.period)


def bench_config(duration: float, tolerant: bool):
    cfg = load_config()
    loop = {"clock": "real", "duration": duration}
    if tolerant:
        # keep a run going through the stalls of a loaded machine, so its whole timing
        # distribution is measured (the safety stops would end it at the first long stall)
        loop["max_missed_in_row"] = 10 ** 9
        cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, master_timeout_ms=1e9))
        safety = {"angle_limit": math.pi}          # the widest the config allows
        return cfg.replace(loop=loop, safety=safety), {"loop": loop, "safety": safety}
    return cfg.replace(loop=loop), {"loop": loop}


def one_run(duration: float, log: bool, path: Path, tolerant: bool = True, probe_crash: bool = False
            ) -> tuple[dict, SessionWriter | None, object, list[float]]:
    cfg, overrides = bench_config(duration, tolerant)
    writer = SessionWriter(path, cfg, overrides=overrides) if log else None
    probe = CrashProbe(writer, cfg.control.loop.period) if log and probe_crash else None
    if probe is not None:
        probe.start()
    try:
        result = execute(cfg, None, quiet=True, sink=writer)
    finally:
        if probe is not None:
            probe.done.set()
            probe.join()
        if writer is not None:
            writer.close()
    return timing(result), writer, result, probe.lost_s if probe is not None else []


def line(label: str, t: dict) -> str:
    return (f"{label:<12} ticks {t['ticks']:>6}  missed deadlines {t['missed']:>5} ({t['missed'] / t['ticks'] * 100:5.2f} %)"
            f"  lost {t['lost']:>4}  | lateness p50/p99/p99.9/max {t['late50']:6.0f} {t['late99']:7.0f} "
            f"{t['late999']:7.0f} {t['latemax']:7.0f} µs | SYNC→command p50/p99/p99.9/max {t['lat50']:5.0f} "
            f"{t['lat99']:6.0f} {t['lat999']:6.0f} {t['latmax']:6.0f} µs")


def hot_path_cost(n: int = 200_000) -> tuple[float, float, float]:
    """ns per frame() call: NullSink vs SessionWriter, and per tick(): the store alone (the writer
    process is kept asleep meanwhile, or its draining would share the cores)."""
    cfg = load_config().replace(loop={"clock": "real", "duration": 1.0})
    msg = can.Message(arbitration_id=0x220, is_extended_id=False, data=bytearray(4))
    null = NullSink()
    with tempfile.TemporaryDirectory() as d:
        w = SessionWriter(Path(d) / "hot.mcap", cfg, poll=3600.0, ring_frames=1 << 18)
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


def encoding_cost(path: Path) -> tuple[float, float, float, float]:
    """µs per message in the writer process: CDR records of frames (numpy, a batch at a time),
    of tick rows, zstd of the frame records, and the whole frame path of writer_proc."""
    from rig.session.writer_proc import FrameLog, open_session_mcap
    s = load_session(path, frames=True)
    fr = s.frame_table
    n = min(len(fr), 100_000)
    ring = np.zeros(n, S.RING_DTYPE)
    ring["ts"], ring["wall"], ring["id"] = fr.columns["timestamp"][:n], fr.columns["timestamp"][:n], fr.columns["id"][:n]
    ring["n"], ring["dlc"], ring["data"] = fr.columns["len"][:n], fr.columns["dlc"][:n], fr.data[:n]
    ring["flags"] = np.where(fr.columns["tx"][:n], S.F_TX, 0)
    log = np.arange(n, dtype=np.int64)
    t0 = time.perf_counter()
    recs, _ = S.frame_records(ring, (1, 2), (0, 0), log)
    t_frame = (time.perf_counter() - t0) / n
    m = min(s.n, 60_000)
    t0 = time.perf_counter()
    S.tick_records({k: v[:m] for k, v in s.ticks.items()}, 0, 3, np.arange(m, dtype=np.int64))
    t_tick = (time.perf_counter() - t0) / m
    import zstandard
    t0 = time.perf_counter()
    zstandard.ZstdCompressor(level=3).compress(recs)
    t_zstd = (time.perf_counter() - t0) / n
    mcap, ch = open_session_mcap(io.BytesIO(), 4 << 20)
    log_ = FrameLog(mcap, ch, True, 0, 0)
    t0 = time.perf_counter()
    log_.add(ring.tobytes())
    mcap.finish()
    t_all = (time.perf_counter() - t0) / n
    return t_frame * 1e6, t_tick * 1e6, t_zstd * 1e6, t_all * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, metavar="S",
                    help="length of each real-clock timing run, s (default 60)")
    ap.add_argument("--repeat", type=int, default=1, metavar="N",
                    help="pairs of timing runs, logging off and on, alternating (default 1)")
    ap.add_argument("--keep", type=Path, default=None, metavar="PATH", help="keep the last logged session here")
    ap.add_argument("--strict", action="store_true",
                    help="keep the safety stops (encoder silent, master lost): a loaded machine's run may end early")
    ap.add_argument("--file-duration", type=float, default=None, metavar="S",
                    help="one more logged run of S s for the file/write-rate/report figures "
                         "(default: the last timing run's file)")
    ap.add_argument("--probe-duration", type=float, default=10.0, metavar="S",
                    help="length of the extra logged run that measures what a crash would lose, s "
                         "(default 10; 0: skip it)")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start; real clock, "
          f"embedded simulated device, {args.duration:g} s runs"
          + ("" if args.strict else " (safety stops relaxed: the timing of whole runs is measured)"))
    tmp = Path(tempfile.mkdtemp(prefix="session-figures-"))
    offs, ons = [], []
    last = None
    lost: list[float] = []
    for i in range(args.repeat):
        for log in ((False, True) if i % 2 == 0 else (True, False)):
            t, w, result, _ = one_run(args.duration, log, tmp / f"s{i}.mcap", not args.strict)
            (ons if log else offs).append(t)
            print(line(f"logging {'on' if log else 'off'}", t) + f"  [{result.reason}]", flush=True)
            if w is not None:
                last = w
    print(f"load average {os.getloadavg()[0]:.2f} after the runs")
    for label, runs in (("off (median)", offs), ("on (median)", ons)):
        if len(runs) > 1:
            print(line(label, {k: statistics.median(r[k] for r in runs) for k in runs[0]}))
    if args.file_duration:
        _, last, result, _ = one_run(args.file_duration, True, tmp / "file.mcap", not args.strict)
        print(f"file run: {args.file_duration:g} s logged, {result.reason}")
    assert last is not None
    size = last.path.stat().st_size
    msgs = last.frames_written + last.ticks_written + last.events_written
    s_dur = last.ticks_written * 1e-3          # the data's span (a run a fault ended is shorter)
    print(f"session file: {size / 1e6:.2f} MB for {s_dur:g} s ({size / s_dur / 1e3:.0f} kB/s written), "
          f"{msgs} messages ({msgs / s_dur:.0f}/s: {last.frames_written} frames, {last.ticks_written} ticks); "
          f"{size / msgs:.1f} bytes/message after zstd")
    print(f"writer process: {last.cpu_s:.2f} s CPU for {s_dur:g} s ({last.cpu_s / s_dur * 100:.1f} % of a core, "
          f"{msgs / max(last.cpu_s, 1e-9):.0f} messages per CPU-second; no logging thread in the rig process); "
          f"max backlog {last.max_backlog} "
          f"items, dropped {last.dropped}")
    if args.probe_duration > 0:
        _, _, _, lost = one_run(args.probe_duration, True, tmp / "probe.mcap", not args.strict, probe_crash=True)
    if lost:
        print(f"a crash would lose (file on disk vs the loop's tick, {len(lost)} probes during the runs; the "
              f"probe reads the whole file, so it also loads the machine): median {statistics.median(lost):.2f} s, "
              f"max {max(lost):.2f} s of data")
    null_ns, frame_ns, tick_ns = hot_path_cost()
    print(f"hot path: sink.frame() {frame_ns:.0f} ns per call (NullSink {null_ns:.0f} ns), sink.tick() {tick_ns:.0f} ns")
    j, tk, b, add = encoding_cost(last.path)
    print(f"writer cost per message: CDR frame record {j:.3f} µs, CDR tick record {tk:.3f} µs, zstd of a frame "
          f"record {b:.3f} µs, the whole frame path with chunks {add:.3f} µs")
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
