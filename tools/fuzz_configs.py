"""``tools/fuzz.py configs``: mutated copies of configs/ through load_config and `rig run`;
prints tried / handled / traceback / hang / silent per mutation class.

    python tools/fuzz.py configs --n 2000 --seed 7          # mutated configs/ directories
    python tools/fuzz.py configs --n 300 --cli 50           # ... and 50 of them through `rig run`

The tests run the same mutations under fixed seeds (tests/test_config_fuzz.py,
tests/config_mutations.py); this runs any seed, for as long as one likes, with a time limit per
example that turns a hang into a count instead of a stuck run.
"""
from __future__ import annotations

import argparse
import collections
import contextlib
import io
import random
import signal
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

KINDS = ("handled", "ok", "traceback", "hang", "silent", "bad message")


class Hang(Exception):
    pass


@contextlib.contextmanager
def time_limit(seconds: float):
    """SIGALRM after ``seconds``: a hang becomes a Hang exception (main thread only)."""
    def alarm(signum, frame):
        raise Hang()
    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def print_table(title: str, counts: dict[str, collections.Counter], columns: tuple[str, ...] = KINDS) -> None:
    """One row per class: tried, handled (= refused in one line + loaded exactly as written),
    those two apart, then each kind of mishandling."""
    print(title)
    rest = [c for c in columns if c not in ("handled", "ok")]
    head = ["class", "tried", "handled", "refused", "loaded as written"] + rest
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    total: collections.Counter = collections.Counter()

    def row(name: str, c: collections.Counter) -> str:
        cells = [name, sum(c.values()), c["handled"] + c["ok"], c["handled"], c["ok"]] + [c[k] for k in rest]
        return "| " + " | ".join(map(str, cells)) + " |"
    for cls in sorted(counts):
        total.update(counts[cls])
        print(row(cls, counts[cls]))
    print(row("**all**", total))


# ------------------------------------------------------------------------- configs

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n", type=int, default=1000, help="mutations to try (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the run (each example's seed derives from it)")
    p.add_argument("--cli", type=int, default=0, metavar="N",
                   help="also run the first N examples through `rig run` (in-process, lockstep 0.3 s)")
    p.add_argument("--limit", type=float, default=10.0, metavar="S", help="seconds before an example is a hang")
    p.add_argument("--show", type=int, default=10, help="print this many mishandled examples")


def _cli_outcome(d: Path, expected: str) -> tuple[str, str]:
    """`rig run` on a mutated directory: its exit, output and the judge must agree."""
    from rig.cli import main
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["run", "--config", str(d), "--clock", "sim", "--duration", "0.3", "--quiet", "--no-log"])
    e = err.getvalue()
    if code == 2:
        ok = e.count("\n") == 1 and e.startswith("rig: config error: " + str(d.parent))
        return ("handled" if ok and expected == "handled" else "bad message"), e.strip()[:200]
    if code in (0, 1) and expected == "ok" and "shutdown: amplifier disabled" in out.getvalue():
        return "ok", ""
    return "silent", f"exit {code}, judge said {expected}: {e.strip()[:160]}"


def main(args: argparse.Namespace) -> int:
    from tests.config_mutations import CLASSES, Outcome, base_texts, judge, mutate, write_mutant
    texts = base_texts()
    rng = random.Random(args.seed)
    counts: dict[str, collections.Counter] = {c: collections.Counter() for c in CLASSES}
    cli_counts: dict[str, collections.Counter] = {c: collections.Counter() for c in CLASSES}
    bad: list[str] = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as td:
        for i in range(args.n):
            cls = rng.choice(CLASSES)
            seed = rng.randrange(2 ** 32)
            d = Path(td) / f"m{i}"
            try:
                with time_limit(args.limit):
                    write_mutant(d, texts, mutate(texts, cls, seed))
                    outcome = judge(d)
            except Hang:
                outcome = Outcome("hang", f"no outcome within {args.limit:g} s")
            counts[cls][outcome.kind] += 1
            if outcome.kind not in ("handled", "ok"):
                bad.append(f"{cls} seed {seed}: {outcome.kind}: {outcome.detail}")
            if i < args.cli:
                try:
                    with time_limit(args.limit * 3):
                        kind, detail = _cli_outcome(d, outcome.kind)
                except Hang:
                    kind, detail = "hang", "rig run did not return"
                except Exception as exc:      # noqa: BLE001 - a traceback out of main() is what we count
                    kind, detail = "traceback", f"{type(exc).__name__}: {str(exc)[:160]}"
                cli_counts[cls][kind] += 1
                if kind not in ("handled", "ok"):
                    bad.append(f"[cli] {cls} seed {seed}: {kind}: {detail}")
    wall = time.perf_counter() - t0
    print_table(f"configs: {args.n} mutations, run seed {args.seed}, {wall:.1f} s "
                f"(handled: refused in one line naming the file, or loaded exactly as written)", counts)
    if args.cli:
        print()
        print_table(f"the first {args.cli} through `rig run --clock sim --duration 0.3`", cli_counts)
    for line in bad[:args.show]:
        print("  " + line)
    return 0 if not bad else 1
