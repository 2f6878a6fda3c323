#!/usr/bin/env python3
"""What session logging adds to a lockstep tick, in calls: cProfile call counts per tick of the
same lockstep run through `rig run`'s code path (rig.commands.run.execute), logging off and on.

    python benchmarks/logging_calls.py                 # foh, 5 s
    python benchmarks/logging_calls.py --scheme edge --duration 2

Counts, not times: they do not depend on the machine's load (cProfile's own overhead inflates
every time it would print). Each row is a function whose calls per tick differ between the runs.
"""
from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig import runner  # noqa: E402
from rig.commands.run import execute  # noqa: E402
from rig.config.load import load_config  # noqa: E402
from rig.session.writer import SessionWriter  # noqa: E402


def calls(scheme: str, duration: float, logged: bool) -> dict[str, int]:
    base = load_config()
    runner.run(base.replace(loop={"clock": "sim", "duration": 0.05}, sensing={"scheme": scheme}))   # imports
    cfg = base.replace(loop={"clock": "sim", "duration": duration}, sensing={"scheme": scheme})
    with tempfile.TemporaryDirectory() as tmp:
        writer = SessionWriter(Path(tmp) / "s.mcap", cfg) if logged else None
        prof = cProfile.Profile()
        prof.enable()
        try:
            execute(cfg, None, quiet=True, sink=writer)
        finally:
            if writer is not None:
                writer.close()
            prof.disable()
    out: dict[str, int] = {}
    for (path, line, name), (_cc, ncalls, *_rest) in pstats.Stats(prof).stats.items():
        where = f"{Path(path).name}:{line} {name}" if path != "~" else name
        out[where] = out.get(where, 0) + ncalls
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scheme", default="foh")
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds (default 5)")
    args = ap.parse_args()
    ticks = round(args.duration * 1000)
    off, on = calls(args.scheme, args.duration, False), calls(args.scheme, args.duration, True)
    rows = []
    for name in set(off) | set(on):
        d = (on.get(name, 0) - off.get(name, 0)) / ticks
        if abs(d) >= 0.5:                      # per-tick differences, not the writer's set-up and close
            rows.append((d, name, off.get(name, 0) / ticks, on.get(name, 0) / ticks))
    print(f"{args.scheme}, {ticks} lockstep ticks: calls per tick, logging off → on")
    for d, name, a, b in sorted(rows, key=lambda r: (-r[0], r[1])):
        print(f"  {d:+5.1f}  ({a:4.1f} → {b:4.1f})  {name}")
    print(f"  total Python and C calls per tick: {sum(off.values()) / ticks:.1f} → {sum(on.values()) / ticks:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
