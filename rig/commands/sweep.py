"""``rig sweep FILE --out DIR``: every run of a sweep file in lockstep, batched on local worker
processes or Ray; results.csv (one row per run), timings.csv, summary.md with plots."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..config import DEFAULT_CONFIG_DIR
from ..overrides import ConfigFiles
from ..sweep.engines import EngineError, make_engine
from ..sweep.execute import run_sweep
from ..sweep.plan import plan
from ..sweep.spec import SweepFileError, load_sweep
from .common import add_config_arguments


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path, metavar="FILE", help="sweep file (YAML: duration, fixed, grid, random, "
                                                            "repeat, log; README: Sweeps)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="output directory; rerunning over it skips the runs it already has")
    add_config_arguments(p)
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="worker processes (local) or CPUs of a local Ray (default: one per core)")
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local: a process pool on this machine (default); ray: Ray core tasks")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="Ray cluster to connect to (e.g. auto, ray://head:10001); default: a local Ray")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def main(args: argparse.Namespace) -> int:
    from ..cli import UserError
    if args.jobs is not None and args.jobs < 1:
        raise UserError("--jobs must be at least 1")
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
