#!/usr/bin/env python3
"""What session logging costs the rig process, in load-independent terms (issue #14 follow-up).

    python benchmarks/logging_cost.py                      # this checkout
    python benchmarks/logging_cost.py --root /tmp/old      # the same figures of another checkout's rig

* threads in the rig process during a logged real-clock run (the loop should be alone);
* ns per sink call on the hot path (frame(), tick(), event()), thread CPU time, best of 7,
  the writer process kept asleep;
* CPU seconds of the rig process and of the writer process for a logged 60 s lockstep run,
  counted until the file is closed (and its wall time, which a loaded machine inflates).

Run it from a directory outside the checkouts (the writer process is started with
``python -m``, which would put the current directory first on its path).
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path


def _threads(SessionWriter, execute, load_config) -> list[str]:
    seen: set[str] = set()

    class Probe(SessionWriter):
        def tick(self, k: int) -> None:
            super().tick(k)
            if k == 200:
                seen.update(t.name for t in threading.enumerate())

    cfg = load_config().replace(loop={"clock": "real", "duration": 0.5, "max_missed_in_row": 1_000_000})
    with tempfile.TemporaryDirectory() as d:
        w = Probe(Path(d) / "t.mcap", cfg)
        try:
            execute(cfg, None, quiet=True, sink=w)
        finally:
            w.close()
    return sorted(seen)


def _hot_path(SessionWriter, load_config, n: int = 20_000, reps: int = 7) -> dict[str, float]:
    import can
    cfg = load_config().replace(loop={"clock": "real", "duration": 1.0})
    msg = can.Message(arbitration_id=0x220, is_extended_id=False, data=bytearray(4))
    best = {"frame": float("inf"), "tick": float("inf"), "event": float("inf")}
    clock = time.thread_time_ns
    with tempfile.TemporaryDirectory() as d:
        for rep in range(reps):
            w = SessionWriter(Path(d) / f"hot{rep}.mcap", cfg, poll=3600.0, ring_frames=1 << 18)
            try:
                frame, tick, event = w.frame, w.tick, w.event
                t0 = clock()
                for _ in range(n):
                    frame(msg, True)
                best["frame"] = min(best["frame"], (clock() - t0) / n)
                t0 = clock()
                for k in range(n):
                    tick(k)
                best["tick"] = min(best["tick"], (clock() - t0) / n)
                t0 = clock()
                for k in range(200):
                    event(k * 1e-3, "encoder_missing", tick=k)
                best["event"] = min(best["event"], (clock() - t0) / 200)
            finally:
                w.close()
    return best


def _lockstep_cpu(SessionWriter, execute, load_config, run, schemes: list[str], duration: float) -> list[dict]:
    base = load_config()
    run(base.replace(loop={"clock": "sim", "duration": 0.05}))      # first-run costs aside
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, scheme in enumerate(schemes):
            cfg = base.replace(loop={"clock": "sim", "duration": duration}, sensing={"scheme": scheme})
            w = SessionWriter(Path(tmp) / f"s{i}.mcap", cfg)            # its process started
            self0 = resource.getrusage(resource.RUSAGE_SELF)
            kids0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            result = execute(cfg, None, quiet=True, sink=w)
            w.close()                                                    # counted until the file is closed
            wall = time.perf_counter() - t0
            self1 = resource.getrusage(resource.RUSAGE_SELF)
            kids1 = resource.getrusage(resource.RUSAGE_CHILDREN)        # the writer, reaped by close()
            out.append({"scheme": scheme, "ticks": result.counters.ticks, "wall_s": round(wall, 3),
                        "rig_cpu_s": round(self1.ru_utime + self1.ru_stime - self0.ru_utime - self0.ru_stime, 3),
                        "writer_cpu_s": round(kids1.ru_utime + kids1.ru_stime - kids0.ru_utime - kids0.ru_stime, 3),
                        "frames": w.frames_written, "dropped": w.dropped})
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1],
                   help="the checkout whose rig to measure (default: this one)")
    p.add_argument("--schemes", default="foh,zoh")
    p.add_argument("--duration", type=float, default=60.0, help="lockstep run length, simulated s")
    args = p.parse_args(argv)
    sys.path.insert(0, str(args.root))
    from rig import runner
    from rig.commands.run import execute
    from rig.config.load import load_config
    from rig.session.writer import SessionWriter
    import os
    load = os.getloadavg()[0]
    figures = {"root": str(args.root), "load_at_start": load,
               "threads": _threads(SessionWriter, execute, load_config),
               "hot_path_ns": {k: round(v) for k, v in _hot_path(SessionWriter, load_config).items()},
               "lockstep": _lockstep_cpu(SessionWriter, execute, load_config, runner.run,
                                         args.schemes.split(","), args.duration),
               "load_at_end": os.getloadavg()[0]}
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
