"""``rig experiment configs/table4.yaml [--iface X]``: all four schemes, logged, then the report."""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from ..config import load_config
from ..loop import EXIT_INTERRUPTED, EXIT_OK
from ..session.experiment import config_dir, load_experiment, session_path
from ..stats import error_stats, steady_state_slice
from ..startup import deferred_signals
from .common import add_hardware_argument, add_live_arguments, add_stability_argument, check_stable, live_options
from .run import close_session, execute, open_session


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("experiment", type=Path, metavar="EXPERIMENT.yaml", help="e.g. configs/table4.yaml")
    p.add_argument("--iface", default=None, metavar="IFACE",
                   help="CAN bus (as rig run --iface); default: the file's iface, else the embedded simulated device")
    p.add_argument("--clock", choices=("auto", "real", "sim"), default=None,
                   help="override the file's clock (auto: sim on the embedded device, real on a bus)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="override the file's duration")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="override the file's output directory")
    p.add_argument("--quiet", action="store_true", help="no live progress line")
    add_hardware_argument(p)
    add_stability_argument(p)
    add_live_arguments(p)   # each scheme's session is served in turn on the same address


def main(args: argparse.Namespace) -> int:
    from ..cli import UserError
    from ..session.reader import load_session
    from ..session.report import write_report
    from .report import print_table
    exp = load_experiment(args.experiment)
    changes = {k: v for k, v in (("clock", args.clock), ("duration", args.duration),
                                 ("output", str(args.out) if args.out else None), ("iface", args.iface))
               if v is not None}
    try:
        exp = dataclasses.replace(exp, **changes)
        exp.validate()
    except ValueError as exc:
        raise UserError(f"command line: {exc}") from None
    live = live_options(args)
    base = load_config(config_dir(exp, args.experiment))
    configs = []
    for scheme in exp.schemes:            # every scheme's loop is checked before the first run starts
        overrides = {"loop": {"clock": exp.resolved_clock(), "duration": exp.duration}, "sensing": {"scheme": scheme}}
        if args.hardware:
            overrides["hardware"] = args.hardware
        try:
            cfg = base.replace(**overrides)
        except ValueError as exc:
            raise UserError(f"command line: {exc}") from None
        check_stable(cfg, args)
        configs.append((scheme, overrides, cfg))
    paths: list[Path] = []
    code = EXIT_OK
    n = len(exp.schemes)
    for i, (scheme, overrides, cfg) in enumerate(configs, start=1):
        path = session_path(exp, i, scheme)
        with deferred_signals():
            writer = open_session(cfg, path, exp.iface, overrides, live=live)
        try:
            result = execute(cfg, exp.iface, args.quiet, writer, label=f"[{i}/{n}] ")
        finally:
            line = close_session(writer)
        paths.append(path)
        c = cfg.control
        rec = result.records
        w = steady_state_slice(rec["t"], c.loop.settle_time, c.trajectory.frequency, c.loop.period)
        st = error_stats(rec["error"], w, c.trajectory.amplitude)
        pp = f"peak-to-peak {st.pp_percent:.4f} %" if st else "no steady state"
        print(f"[{i}/{n}] {scheme}: {result.reason}, {pp}, missed deadlines {result.counters.missed_deadlines}, "
              f"lost {result.counters.missed_samples}", flush=True)
        print(f"      {line}", flush=True)
        if result.exit_code != EXIT_OK:
            code = result.exit_code
        if result.exit_code == EXIT_INTERRUPTED:
            print("experiment interrupted: reporting the sessions so far", file=sys.stderr)
            break
        if exp.pause and i < n:
            time.sleep(exp.pause)
    report = write_report([load_session(p) for p in paths], exp.output)
    print_table(report)
    print(f"report: {report}")
    return code
