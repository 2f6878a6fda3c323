"""``tools/fuzz.py sessions``: damaged session files against every reader (issue 11).

Records one lockstep session (small chunks, so every damage class has chunks to hit), then
for N seeded rounds picks a damage class (rig/session/damage.py), damages a copy and reads
it the way ``rig report``, ``rig replay`` and ``can.LogReader`` do (every N-th file also
through the commands themselves: report, replay --sensing all, --rerun, --to). Each outcome is
*handled* (reported damaged, torn or not a session in one line, or read equal to the
original) or *mishandled* (a traceback or a silent wrong result); a round that takes longer
than --timeout s counts as a hang. Prints tried / handled per class.
"""
from __future__ import annotations

import argparse
import random
import signal
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rounds", type=int, default=1000, help="damaged files to try (default 1000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=0.5, help="s of lockstep session to damage")
    p.add_argument("--chunk-size", type=int, default=8 * 1024)
    p.add_argument("--timeout", type=float, default=10.0, help="s per round before it counts as a hang")
    p.add_argument("--show", type=int, default=5, help="mishandled cases to print")
    p.add_argument("--report-records", type=int, default=0, metavar="N",
                   help="instead: N variants, each one bit flipped in a record of each MCAP record type in turn "
                        "(metadata and attachments included), every one through `rig report`")
    p.add_argument("--commands-every", type=int, default=10, metavar="N",
                   help="every N-th damaged file also goes through rig report / replay --sensing / --rerun / --to "
                        "(0: never)")


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang()


def record(path: Path, duration: float, chunk_size: int) -> None:
    from rig.commands.run import execute
    from rig.config.load import load_config
    from rig.session.writer import SessionWriter
    cfg = load_config().replace(loop={"clock": "sim", "duration": duration}, sensing={"scheme": "foh"})
    w = SessionWriter(path, cfg, chunk_size=chunk_size)
    try:
        execute(cfg, None, quiet=True, sink=w)
    finally:
        w.close()


def report_one(path: Path, out: Path) -> str:
    """`rig report` on one damaged file: 'named' (no traceback, exit 0/2, the file named as damaged or
    torn in one line) or 'MISHANDLED: …'."""
    import contextlib
    import io
    from rig.cli import main as rig
    o, e = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
            code = rig(["report", str(path), "-o", str(out), "--force"])
    except BaseException as exc:                # noqa: BLE001 - an escape is what this counts
        return f"MISHANDLED: {type(exc).__name__}: {str(exc)[:100]}"
    err = e.getvalue()
    if "Traceback" in err + o.getvalue() or code not in (0, 2):
        return f"MISHANDLED: exit {code}"
    lines = [line for line in err.splitlines() if str(path) in line]
    if len(lines) != 1 or not ("damaged" in lines[0] or "torn" in lines[0]):
        return f"MISHANDLED: not named as damaged ({err.strip()[:160]!r})"
    return "named"


def report_records(args: argparse.Namespace) -> int:
    """--report-records: record-targeted bit flips, each through `rig report`."""
    from mcap.opcode import Opcode
    from rig.session.damage import record_flip, records
    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory(prefix="rig-fuzz-report-") as d:
        path = Path(d) / "s.mcap"
        record(path, args.duration, args.chunk_size)
        data = path.read_bytes()
        kinds = sorted({op for op, _, _ in records(data)})
        report_one(path, Path(d) / "warm-up")   # the first report imports matplotlib: not timed as a round
        tried, named, shown = Counter(), Counter(), 0
        t0 = time.perf_counter()
        signal.signal(signal.SIGALRM, _alarm)
        for i in range(args.report_records):
            op = kinds[i % len(kinds)]
            bad = Path(d) / "bad.mcap"
            bad.write_bytes(record_flip(data, op, random.Random(rng.randrange(1 << 32))))
            signal.setitimer(signal.ITIMER_REAL, args.timeout)
            try:
                verdict = report_one(bad, Path(d) / "report")
            except _Hang:
                verdict = f"MISHANDLED: hang (> {args.timeout:g} s)"
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
            name = Opcode(op).name.lower()
            tried[name] += 1
            if verdict == "named":
                named[name] += 1
            elif shown < args.show:
                shown += 1
                print(f"  {name}: {verdict}", file=sys.stderr)
        wall = time.perf_counter() - t0
    print(f"rig report on {args.report_records} record-flipped variants, seed {args.seed}, {args.duration:g} s "
          f"lockstep session ({len(data)} bytes), {wall:.1f} s")
    print("| record type | variants | named as damaged, no traceback |")
    print("|---|--:|--:|")
    for name in sorted(tried):
        print(f"| {name} | {tried[name]} | {named[name]} |")
    print(f"| **all** | **{sum(tried.values())}** | **{sum(named.values())}** |")
    return 0 if sum(named.values()) == sum(tried.values()) else 1


def main(args: argparse.Namespace) -> int:
    from rig.session.damage import DAMAGE, check, check_commands, layout
    from rig.session.reader import load_session
    if args.report_records:
        return report_records(args)
    with tempfile.TemporaryDirectory(prefix="rig-fuzz-sessions-") as d:
        path = Path(d) / "s.mcap"
        record(path, args.duration, args.chunk_size)
        original = load_session(path, frames=True)
        data = path.read_bytes()
        lay = layout(data)
        rng = random.Random(args.seed)
        tried, handled, shown = Counter(), Counter(), 0
        verdicts: Counter = Counter()
        signal.signal(signal.SIGALRM, _alarm)
        t0 = time.perf_counter()
        kinds = sorted(DAMAGE)
        for i in range(args.rounds):
            kind = kinds[i % len(kinds)]
            seed = rng.randrange(1 << 32)
            bad = Path(d) / "bad.mcap"
            bad.write_bytes(DAMAGE[kind](data, lay, random.Random(seed)))
            tried[kind] += 1
            signal.setitimer(signal.ITIMER_REAL, args.timeout)
            try:
                verdict = check(bad, original)
                if verdict.startswith("handled") and args.commands_every and i % args.commands_every == 0:
                    commands = check_commands(bad, Path(d) / "report")
                    verdict = verdict if commands.startswith("handled") else commands
            except _Hang:
                verdict = f"MISHANDLED: hang (> {args.timeout:g} s)"
            except Exception:                   # noqa: BLE001 - a traceback is what this tool counts
                verdict = "MISHANDLED: traceback " + traceback.format_exc().strip().splitlines()[-1][:100]
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
            verdicts[verdict.split(":")[0] + ": " + verdict.split(": ", 1)[1].split(",")[0]] += 1
            if verdict.startswith("handled"):
                handled[kind] += 1
            elif shown < args.show:
                shown += 1
                print(f"  {kind} (seed {seed}): {verdict}", file=sys.stderr)
        wall = time.perf_counter() - t0
    print(f"session damage: {args.rounds} rounds, seed {args.seed}, {args.duration:g} s lockstep session "
          f"({len(data)} bytes, {len(lay.chunks)} chunks), {wall:.1f} s")
    print("| damage class | tried | handled |")
    print("|---|--:|--:|")
    for kind in kinds:
        print(f"| {kind} | {tried[kind]} | {handled[kind]} |")
    print(f"| **all** | **{sum(tried.values())}** | **{sum(handled.values())}** |")
    print("\noutcomes: " + ", ".join(f"{k} {v}" for k, v in verdicts.most_common()))
    return 0 if sum(handled.values()) == sum(tried.values()) else 1
