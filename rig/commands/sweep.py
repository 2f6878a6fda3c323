"""``rig sweep FILE --out DIR``: every run of a sweep file in lockstep, batched on local worker
processes or Ray; results.csv (one row per run), timings.csv, summary.md with plots."""
from __future__ import annotations

import argparse
from pathlib import Path

from rig.config.schema import DEFAULT_CONFIG_DIR
from rig.config.files import ConfigFiles
from rig.sweep.engines import EngineError, make_engine
from rig.sweep.execute import run_sweep
from rig.sweep.plan import plan
from rig.sweep.spec import SweepFileError, load_sweep
from rig.commands.common import add_config_arguments
from rig.output import check_folder
from rig.sweep.store import RUNS_LOG

OUTPUTS = (RUNS_LOG, "results.csv", "results.parquet", "timings.csv", "summary.md", "sessions")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path, metavar="FILE", help="sweep file (YAML: duration, fixed, grid, random, "
                                                            "repeat, log; docs/sweeps.md)")
    p.add_argument("-o", "--out", type=Path, required=True, metavar="DIR",
                   help="output directory; rerunning over it skips the runs it already has")
    p.add_argument("--force", action="store_true",
                   help="write into DIR though it holds sweep outputs without this sweep's runs.jsonl")
    add_config_arguments(p)
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="worker processes (local) or CPUs of a local Ray (default: one per core)")
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local: a process pool on this machine (default); ray: Ray core tasks")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="Ray cluster to connect to (e.g. auto, ray://head:10001); default: a local Ray")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def main(args: argparse.Namespace) -> int:
    from rig.cli import UserError
    if args.jobs is not None and args.jobs < 1:
        raise UserError("--jobs must be at least 1")
    # rig.output's rule: a folder with a sweep's journal (runs.jsonl) is that sweep, resumed (its
    # results are rewritten from the journal); any other earlier output there needs --force
    check_folder(args.out, "--out", OUTPUTS, args.force or (args.out / RUNS_LOG).is_file(), (args.file,))
    files = ConfigFiles.read(args.config if args.config is not None else DEFAULT_CONFIG_DIR)
    try:
        spec = load_sweep(args.file, files.mappings)
        runs = plan(spec, files, str(args.file))
        engine = make_engine(args.engine, args.jobs, args.address)
    except (SweepFileError, EngineError) as exc:
        raise UserError(str(exc)) from None
    n_refused = sum(r.task is None for r in runs)
    print(f"rig sweep: {len(runs)} runs ({n_refused} refused by the config checks) from {args.file}, "
          f"engine {engine.name}, → {args.out}", flush=True)
    try:
        rep = run_sweep(spec, runs, files, args.out, engine, str(args.file), show_progress=not args.quiet)
    except EngineError as exc:
        raise UserError(str(exc), code=1) from None
    except OSError as exc:
        raise UserError(f"{exc.filename or args.out}: cannot write ({exc.strerror or exc})", code=1) from None
    except KeyboardInterrupt:
        raise UserError(f"interrupted; finished runs are kept in {args.out}/runs.jsonl — the same command "
                        f"resumes", code=130) from None
    print(f"rig sweep: {rep.rows} rows — {rep.ran} run now, {rep.resumed} resumed, {rep.refused} refused, "
          f"{rep.failed} stopped before the end; {rep.wall_s:.1f} s wall\n"
          f"written {rep.results}, {rep.summary}, timings.csv; {rep.parquet}")
    return 0
