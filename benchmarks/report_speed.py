#!/usr/bin/env python3
"""How long `rig report` of one session takes, from the command line and by part.

    python benchmarks/report_speed.py SESSION.mcap                  # median of 5
    python benchmarks/report_speed.py S.mcap --baseline /tmp/base   # interleaved with another source tree

Parts (each the median of --repeat, in fresh processes where it is about start-up):
  wall      `rig report S -o DIR` as a user runs it (the installed entry point, or
            ``python -m rig.cli`` from --baseline's tree)
  startup   `rig --help` (interpreter + the CLI without any sub-command's work)
  imports   the modules `rig report` needs, matplotlib included, in a fresh interpreter
  load      rig.session.reader.load_session (in-process)
  render    write_report: statistics, both figures, report.md (in-process, imports done)
Not a test: it prints. The machine's load average is printed beside the figures.
"""
from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

IMPORTS = ("import rig.cli, rig.commands.report, rig.session.report, rig.session.reader, rig.analysis.plot_canvas; "
           "rig.analysis.plot_canvas.matplotlib_classes()")          # matplotlib as the report imports it


CPU: dict[str, list[float]] = {}    # label → CPU seconds (user + sys) of each timed child


def timed(cmd: list[str], env: dict[str, str] | None = None, label: str = "", cwd: Path | None = None) -> float:
    """Wall seconds of one run; its CPU seconds go to CPU[label] (less sensitive to a loaded machine).
    ``cwd`` is a neutral directory: run from a checkout, ``python -m`` would import that checkout's
    rig (the current directory comes first on sys.path) instead of --baseline's."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=env, cwd=cwd)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    CPU.setdefault(label, []).append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    return wall


def rig_cmd(tree: Path | None) -> tuple[list[str], dict[str, str] | None]:
    if tree is None:
        exe = shutil.which("rig", path=str(Path(sys.executable).parent)) or "rig"
        return [exe], None
    return [sys.executable, "-m", "rig.cli"], dict(os.environ, PYTHONPATH=str(tree))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("session", type=Path, metavar="SESSION.mcap")
    ap.add_argument("--repeat", type=int, default=5, metavar="N", help="runs per figure (default 5)")
    ap.add_argument("--baseline", type=Path, default=None, metavar="TREE",
                    help="a source tree (importable with PYTHONPATH=TREE) to time interleaved with this one")
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="report-speed-"))
    session = args.session.resolve()
    trees: dict[str, Path | None] = {"this": None}
    if args.baseline is not None:
        trees["baseline"] = args.baseline
    wall: dict[str, list[float]] = {k: [] for k in trees}
    startup: dict[str, list[float]] = {k: [] for k in trees}
    imports: list[float] = []
    print(f"load average {os.getloadavg()[0]:.2f} at start, {os.cpu_count()} cores", flush=True)
    for i in range(args.repeat):
        for name, tree in trees.items():           # interleaved: a load change hits both alike
            cmd, env = rig_cmd(tree)
            # a new folder each time: a report never replaces an earlier one without --force
            wall[name].append(timed(cmd + ["report", str(session), "-o", str(out / f"{name}-{i}")], env, name, out))
            startup[name].append(timed(cmd + ["--help"], env, name + " help", out))
        imports.append(timed([sys.executable, "-c", IMPORTS], label="imports", cwd=out))
    from rig.session.reader import load_session
    from rig.analysis.plot_canvas import matplotlib_classes
    from rig.session.report import write_report
    matplotlib_classes()           # imports are timed above, not here
    loads, renders, load_cpu, render_cpu = [], [], [], []
    for _ in range(args.repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        s = load_session(args.session)
        t1, c1 = time.perf_counter(), time.process_time()
        write_report([s], out / "inproc", force=True)   # this benchmark's own folder, rendered again each round
        t2, c2 = time.perf_counter(), time.process_time()
        loads.append(t1 - t0)
        renders.append(t2 - t1)
        load_cpu.append(c1 - c0)
        render_cpu.append(c2 - c1)
    med = statistics.median
    print(f"session {args.session}: {s.n} ticks ({s.n * s.period:g} s), {args.session.stat().st_size / 1e6:.1f} MB")
    for name in trees:
        print(f"{name:>8}: `rig report` wall median {med(wall[name]):.3f} s (min {min(wall[name]):.3f}, "
              f"CPU median {med(CPU[name]):.3f} s); `rig --help` {med(startup[name]):.3f} s wall, "
              f"{med(CPU[name + ' help']):.3f} s CPU   [walls {', '.join(f'{x:.2f}' for x in wall[name])}]")
    print(f"    this: imports (interpreter + rig report's modules + matplotlib) {med(imports):.3f} s wall "
          f"({med(CPU['imports']):.3f} s CPU), "
          f"load_session {med(loads):.3f} s ({med(load_cpu):.3f} s CPU), write_report (stats + figures + md) "
          f"{med(renders):.3f} s ({med(render_cpu):.3f} s CPU; in-process, so after the first run)")
    print(f"load average {os.getloadavg()[0]:.2f} at the end; target: wall <= 1 s on an idle machine "
          f"(on a loaded one, read the CPU figures)")
    shutil.rmtree(out, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
