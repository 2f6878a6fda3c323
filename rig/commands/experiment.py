"""``rig experiment table4|FILE.yaml [--iface X]``: all four schemes, logged, then the report."""
from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import sys
import time
from pathlib import Path

from rig.config.load import load_config
from rig.config_io.strict_yaml import revalidate
from rig.output import OutputRefused, swap_in_folder, temp_folder
from rig.control.loop import EXIT_INTERRUPTED, EXIT_OK
from rig.session.experiment import config_dir, load_experiment, session_path
from rig.analysis.stats import steady_state
from rig.startup import deferred_signals
from rig.commands.common import (add_hardware_argument, add_live_arguments, add_stability_argument, check_stable,
                     config_source, live_options)
from rig.commands.run import close_session, execute, open_session


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("experiment", type=Path, metavar="EXPERIMENT",
                   help="an experiment file (e.g. one `rig init DIR` copied: DIR/table4.yaml), or the name of a "
                        "packaged one: table4")
    p.add_argument("--iface", default=None, metavar="IFACE",
                   help="CAN bus (as rig run --iface); default: the file's iface, else the embedded simulated device")
    p.add_argument("--clock", choices=("auto", "real", "sim"), default=None,
                   help="override the file's clock (auto: sim on the embedded device, real on a bus)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="override the file's duration")
    p.add_argument("-o", "--out", type=Path, default=None, metavar="DIR", help="override the file's output directory")
    p.add_argument("--force", action="store_true",
                   help="replace an earlier experiment's output folder (swapped in only once every scheme ran)")
    p.add_argument("--quiet", action="store_true", help="no live progress line")
    add_hardware_argument(p)
    add_stability_argument(p)
    add_live_arguments(p)   # each scheme's session is served in turn on the same address


def experiment_path(given: Path) -> Path:
    """The file itself, or for a bare name like ``table4`` (no such file here) the packaged experiment."""
    from rig.configs import CONFIG_DIR
    packaged = CONFIG_DIR / f"{given.name}.yaml"
    if not given.exists() and given.suffix == "" and given.parent == Path(".") and packaged.is_file():
        return packaged
    return given


def main(args: argparse.Namespace) -> int:
    from rig.cli import UserError
    from rig.session.reader import load_session
    from rig.session.report import write_report
    from rig.commands.report import print_table
    args.experiment = experiment_path(args.experiment)
    exp = load_experiment(args.experiment)
    changes = {k: v for k, v in (("clock", args.clock), ("duration", args.duration),
                                 ("output", str(args.out) if args.out else None), ("iface", args.iface))
               if v is not None}
    try:
        exp = revalidate(exp, "command line", **changes)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    live = live_options(args)
    base = load_config(config_dir(exp, args.experiment))
    print(f"experiment {args.experiment}: {len(exp.schemes)} sessions of {exp.duration:g} s, "
          f"config {config_source(base)}, output {exp.output}", flush=True)
    configs = []
    for scheme in exp.schemes:            # every scheme's loop is checked before the first run starts
        overrides = {"loop": {"clock": exp.resolved_clock(), "duration": exp.duration}, "sensing": {"scheme": scheme}}
        if args.hardware:
            overrides["hardware"] = args.hardware
        if exp.iface is None:       # the embedded device replays the paper, whose runs start from rest (as rig study)
            overrides["direction_check"] = {"enabled": False}
        try:
            cfg = base.replace(**overrides)
        except ValueError as exc:
            raise UserError(f"command line: {exc}") from None
        check_stable(cfg, args)
        configs.append((scheme, overrides, cfg))
    output = Path(exp.output)
    flag = "--out" if args.out else f"{args.experiment}: output"
    if output.exists() and not output.is_dir():
        raise OutputRefused(f"{output}: is a file; {flag} needs a folder")
    if output.is_dir() and any(output.iterdir()) and not args.force:
        raise OutputRefused(f"{output}: holds an earlier output; {flag} replaces it only with --force "
                            f"(the new one is swapped in only once every scheme ran)")
    tmp: Path | None = None
    try:
        with deferred_signals():             # the new sessions and report, swapped in when complete
            tmp = temp_folder(output)
        paths, code, ran_all = _run_schemes(exp, configs, tmp, args, live)
        # the report names the sessions where they will be, after the swap
        sessions = [dataclasses.replace(load_session(p), path=output / p.relative_to(tmp)) for p in paths]
        report = write_report(sessions, tmp) if sessions else None
    except BaseException:
        if tmp is not None:
            with deferred_signals():
                shutil.rmtree(tmp, ignore_errors=True)
        print(f"experiment failed: {output} left as it was" if output.exists()
              else "experiment failed: nothing written", file=sys.stderr)
        raise
    with deferred_signals():                 # the swap and its clean-up are not torn apart by a Ctrl-C
        where = _place(tmp, output, ran_all, bool(sessions), f"{len(paths)} of {len(configs)} schemes")
    if report is not None and where is not None:
        print_table(where / report.name)
        print(f"report: {where / report.name}")
    if not ran_all and code == EXIT_OK:
        code = 1
    return code


def _run_schemes(exp, configs: list, out: Path, args: argparse.Namespace, live) -> tuple[list[Path], int, bool]:
    """Each scheme's session into ``out``/sessions, in turn; (sessions kept, exit code, every scheme ran)."""
    paths: list[Path] = []
    code = EXIT_OK
    n = len(configs)
    at = dataclasses.replace(exp, output=str(out))
    for i, (scheme, overrides, cfg) in enumerate(configs, start=1):
        path = session_path(at, i, scheme)
        with deferred_signals():
            writer = open_session(cfg, path, exp.iface, overrides, live=live)
        try:
            result = execute(cfg, exp.iface, args.quiet, writer, label=f"[{i}/{n}] ")
        finally:
            line = close_session(writer)
        if writer.kept:
            paths.append(path)
        c = cfg.control
        st = steady_state(result.records, c.loop.settle_time, c.trajectory.frequency, c.loop.period,
                          c.trajectory.amplitude).encoder
        pp = f"peak-to-peak {st.pp_percent:.4f} %" if st else "no steady state"
        print(f"[{i}/{n}] {scheme}: {result.reason}, {pp}, missed deadlines {result.counters.missed_deadlines}, "
              f"lost {result.counters.missed_samples}", flush=True)
        print(f"      {line}", flush=True)
        if result.exit_code != EXIT_OK:
            code = result.exit_code
        if result.exit_code == EXIT_INTERRUPTED:
            print("experiment interrupted", file=sys.stderr)
            return paths, code, False
        if exp.pause and i < n:
            time.sleep(exp.pause)
    return paths, code, code == EXIT_OK


def _place(tmp: Path, output: Path, ran_all: bool, any_session: bool, what: str) -> Path | None:
    """Where the finished temporary folder goes; returns the folder holding the report, or None.

    Every scheme ran cleanly: swapped in for ``output`` (rig.output.swap_in_folder). Otherwise an
    earlier ``output`` is left byte for byte as it was: what ran goes into ``output`` only if there
    was none, else beside it (``OUTPUT.incomplete-TIME``); a run that logged nothing leaves nothing."""
    if ran_all:
        swap_in_folder(tmp, output)
        return output
    if not any_session:
        shutil.rmtree(tmp)
        print(f"experiment failed ({what} ran, none logged anything): "
              + (f"{output} left as it was" if output.exists() else "nothing written"), file=sys.stderr)
        return None
    if not output.exists():
        os.rename(tmp, output)
        print(f"experiment incomplete ({what} ran): {output} holds what ran", file=sys.stderr)
        return output
    kept = output.with_name(f"{output.name}.incomplete-{time.strftime('%Y%m%dT%H%M%S')}")
    os.rename(tmp, kept)
    print(f"experiment incomplete ({what} ran): {output} left as it was; what ran is in {kept}", file=sys.stderr)
    return kept
