"""``tools/fuzz.py writers``: random command sequences against rig.output's write rule (issue 23).

Each sequence starts from a fresh copy of a small folder (two lockstep sessions, a hard link to
one, an earlier report, an earlier experiment, an unrelated file) and runs 2-5 random commands
in it: ``rig run --out``, ``rig replay --rerun [--out]``, ``rig experiment --out``, ``rig report
-o``, each with a random path (an existing session, the command's own input spelled another
way or hard-linked, an unrelated file, a folder, a missing name) and ``--force`` or not. Most
commands run in this process (rig.cli.main); some run as a ``rig`` process that gets a SIGINT
(to its process group, as a terminal's Ctrl-C) while a temporary file of it exists.

After every step: no file that existed before changed (bytes or inode) or vanished unless the
step's ``--force`` named it (its --out file, or a file inside its -o/--out folder) and it was
not the step's input; no temporary file (``.NAME.tmp-…``) anywhere; no traceback; exit 0, 1,
2 or 130. Prints the counts; exit 1 if any check failed.
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EXPERIMENT = "schemes: [zoh, foh]\nduration: 0.3\nclock: sim\nconfig: null\noutput: exp\n"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sequences", type=int, default=300, help="random command sequences (default 300)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sigint", type=float, default=0.25, help="share of steps run as a process that gets a SIGINT")
    p.add_argument("--show", type=int, default=10, help="failures to print")


@dataclass
class Step:
    argv: list[str]
    inputs: list[str] = field(default_factory=list)      # the command's own inputs (relative paths)
    targets: list[str] = field(default_factory=list)     # what --force may replace: a file, or a folder's files
    force: bool = False
    sigint: bool = False


def _snapshot(folder: Path) -> dict[str, tuple[str, int]]:
    out = {}
    for root, _, files in os.walk(folder):
        for name in files:
            p = Path(root) / name
            if p.is_symlink() or not p.is_file():
                continue
            out[str(p.relative_to(folder))] = (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_ino)
    return out


def _temporaries(folder: Path) -> list[str]:
    from rig.output import is_temp_name
    return [str(Path(root, n).relative_to(folder)) for root, dirs, files in os.walk(folder)
            for n in dirs + files if is_temp_name(n)]


def _may_change(rel: str, step: Step) -> bool:
    if not step.force or any(os.path.normpath(rel) == os.path.normpath(i) for i in step.inputs):
        return False
    rel = os.path.normpath(rel)
    return any(rel == os.path.normpath(t) or rel.startswith(os.path.normpath(t) + os.sep) for t in step.targets)


def make_base(base: Path) -> None:
    """The folder every sequence starts from (made once)."""
    from rig.cli import main
    base.mkdir()
    (base / "exp.yaml").write_text(EXPERIMENT, encoding="utf-8")
    (base / "notes.txt").write_text("an unrelated file\n", encoding="utf-8")
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()), _cwd(base):
        for name, scheme in (("a.mcap", "zoh"), ("b.mcap", "foh")):
            assert main(["run", "--clock", "sim", "--duration", "0.3", "--sensing", scheme, "--quiet",
                         "--out", name]) == 0
        assert main(["report", "a.mcap", "-o", "rep"]) == 0
        assert main(["experiment", "exp.yaml", "--quiet"]) == 0


@contextlib.contextmanager
def _cwd(folder: Path):
    old = os.getcwd()
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(old)


def random_step(rng: random.Random, n: int) -> Step:
    """One command with random paths (``n``: a counter for fresh names)."""
    force = rng.random() < 0.6
    kind = rng.choices(("run", "replay", "rerun", "report", "experiment"), (3, 3, 1, 3, 1))[0]
    if kind in ("run", "replay"):
        src = rng.choice(("a.mcap", "b.mcap", "hl.mcap"))
        out = rng.choice((f"new{n}.mcap", f"sub{n}/new.mcap")) if rng.random() < 0.55 else \
            rng.choice(("a.mcap", "b.mcap", "hl.mcap", "./" + src, src, "notes.txt", "rep", "exp/sessions/01_zoh.mcap"))
        if kind == "run":
            argv = ["run", "--clock", "sim", "--duration", rng.choice(("0.2", "0.5", "3")), "--quiet", "--out", out]
            inputs = []
        else:
            argv = ["replay", src, "--rerun", "--out", out]
            inputs = [src, "hl.mcap" if src != "hl.mcap" else "a.mcap"] if src in ("a.mcap", "hl.mcap") else [src]
        return Step(argv + (["--force"] if force else []), inputs, [out], force)
    if kind == "rerun":                       # writes only outside the folder (a temporary directory)
        return Step(["replay", rng.choice(("a.mcap", "b.mcap")), "--rerun"])
    if kind == "report":
        srcs = rng.sample(["a.mcap", "b.mcap", "hl.mcap", "exp/sessions/01_zoh.mcap"], rng.randint(1, 3))
        out = f"rep{n}" if rng.random() < 0.5 else rng.choice(("rep", "exp", "notes.txt", "a.mcap", "."))
        if "a.mcap" in srcs or "hl.mcap" in srcs:
            srcs_same = ["a.mcap", "hl.mcap"]            # one file, two names
        else:
            srcs_same = []
        from rig.session.report import OUTPUTS
        return Step(["report", *srcs, "-o", out] + (["--force"] if force else []), srcs + srcs_same,
                    [os.path.join(out, name) for name in OUTPUTS], force)
    out = f"exp{n}" if rng.random() < 0.5 else rng.choice(("exp", "rep", "notes.txt"))
    return Step(["experiment", "exp.yaml", "--quiet", "--out", out] + (["--force"] if force else []), [], [out], force)


def _in_process(step: Step, folder: Path) -> tuple[int, str]:
    from rig.cli import main
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), _cwd(folder):
        try:
            code = main(step.argv)
        except SystemExit as exc:              # argparse
            code = exc.code if isinstance(exc.code, int) else 2
        except BaseException as exc:           # noqa: BLE001 - an escape is what this fuzzer counts
            import traceback
            return -1, "Traceback " + "".join(traceback.format_exception(exc))[-400:]
    return code, out.getvalue() + err.getvalue()


def _with_sigint(step: Step, folder: Path, rng: random.Random) -> tuple[int, str, bool]:
    """The step as a `rig` process, SIGINTed once a temporary file of it exists (or, if none comes
    within its run, not at all); returns (exit status, output, the signal landed while writing)."""
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli", *step.argv], cwd=folder, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    landed = False
    deadline = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < deadline:
        if _temporaries(folder):
            time.sleep(rng.uniform(0.0, 0.02))
            landed = bool(_temporaries(folder)) and proc.poll() is None
            try:
                os.killpg(proc.pid, signal.SIGINT)
            except ProcessLookupError:
                landed = False
            break
        time.sleep(0.002)
    try:
        out, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        return -9, out + err + "\nhang", landed
    return proc.returncode, out + err, landed


def run_sequence(base: Path, work: Path, rng: random.Random, sigint_share: float, stats: Counter,
                 failures: list[str]) -> None:
    folder = work / "f"
    if folder.exists():
        shutil.rmtree(folder)
    shutil.copytree(base, folder)
    os.link(folder / "a.mcap", folder / "hl.mcap")
    for i in range(rng.randint(2, 5)):
        step = random_step(rng, i)
        step.sigint = rng.random() < sigint_share
        before = _snapshot(folder)
        if step.sigint:
            code, text, landed = _with_sigint(step, folder, rng)
            stats["sigint steps"] += 1
            stats["SIGINTs while a file was being written"] += landed
        else:
            code, text = _in_process(step, folder)
        after = _snapshot(folder)
        stats["steps"] += 1
        wrote = any(after.get(k) != v for k, v in before.items()) or bool(set(after) - set(before))
        stats["steps that wrote something"] += wrote
        stats[f"exit {code}"] += 1
        problems = []
        if code not in (0, 1, 2, 130):
            problems.append(f"exit {code}")
        if "Traceback" in text:
            problems.append("traceback: " + text[text.index("Traceback"):][:300].replace("\n", " | "))
        for rel, sig in before.items():
            if after.get(rel) != sig and not _may_change(rel, step):
                problems.append(f"{rel} {'vanished' if rel not in after else 'changed'}")
        left = _temporaries(folder)
        if left:
            problems.append(f"temporary files left: {left}")
        if problems:
            stats["failed steps"] += 1
            failures.append(f"rig {' '.join(step.argv)}{' (SIGINT)' if step.sigint else ''}: " + "; ".join(problems))
            return                                  # the folder is no longer a known state


def main(args: argparse.Namespace) -> int:
    rng = random.Random(args.seed)
    stats: Counter = Counter()
    failures: list[str] = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="rig-fuzz-writers-") as d:
        base = Path(d) / "base"
        make_base(base)
        for i in range(args.sequences):
            run_sequence(base, Path(d), random.Random(rng.randrange(1 << 32)), args.sigint, stats, failures)
            stats["sequences"] += 1
            if (i + 1) % 25 == 0:               # a long run shows it is alive
                print(f"  … {i + 1} sequences, {stats['steps']} steps, {len(failures)} failed, "
                      f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    wall = time.perf_counter() - t0
    for f in failures[:args.show]:
        print(f"  FAILED {f}", file=sys.stderr)
    print(f"writer fuzz: {stats['sequences']} sequences, {stats['steps']} steps, seed {args.seed}, {wall:.0f} s")
    for key in ("steps that wrote something", "sigint steps", "SIGINTs while a file was being written",
                "failed steps"):
        print(f"  {key}: {stats[key]}")
    print("  exits: " + ", ".join(f"{k.split()[1]} × {v}" for k, v in sorted(stats.items()) if k.startswith("exit ")))
    return 1 if failures else 0
