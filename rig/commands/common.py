"""Options shared by the sub-commands that run the rig."""
from __future__ import annotations

import argparse
from pathlib import Path

from rig.config_io.strict_yaml import ConfigError

from rig.analysis.stability import stability_problem
from rig.config.load import RigConfig, load_config
from rig.sensing import registry as sensing_registry


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None, metavar="DIR",
                   help="config directory with control.yaml, rig.yaml, can.yaml, sim.yaml "
                        "(default: the packaged defaults; `rig init DIR` copies them for editing)")


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument("--iface", default=None, metavar="IFACE",
                   help="CAN bus: vcan0/can0/any SocketCAN name, virtual[:CHANNEL], INTERFACE:CHANNEL "
                        "(python-can), or canrc (python-can's ~/.canrc / $CAN_INTERFACE); default: "
                        "embedded, the simulated device on an in-process bus")
    p.add_argument("--sensing", choices=sensing_registry.names(), default=None,
                   help="sensing scheme (default: control.yaml; rig.sensing's registry, plugins included)")
    p.add_argument("--clock", choices=("real", "sim"), default=None,
                   help="real: wall-clock 1 kHz; sim: lockstep, each SYNC advances exactly T (default: control.yaml)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="seconds of control")
    p.add_argument("--set", action="append", default=[], metavar="PATH=VALUE", dest="settings",
                   help="override any config field, e.g. sensing.filter_cutoff_hz=100, plant.J=0.005 (model "
                        "and simulator), sim.plant.J=0.005 (simulated physics only); repeatable; checked "
                        "like the files (docs/sweeps.md). --sensing/--clock/--duration apply after it")
    add_hardware_argument(p)
    add_stability_argument(p)


def add_hardware_argument(p: argparse.ArgumentParser) -> None:
    from rig.drivers.profiles import available
    p.add_argument("--hardware", default=None, metavar="NAME",
                   help=f"device profile: {', '.join(available())} (default: rig.yaml's hardware, rig_nodes)")


def add_live_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--live", nargs="?", const="127.0.0.1:8765", default=None, metavar="[HOST:]PORT",
                   help="serve the run over the Foxglove WebSocket protocol (default 127.0.0.1:8765; "
                        "no authentication: bind another address only on a network you trust)")
    p.add_argument("--live-tune", action="store_true",
                   help="with --live: let clients set the gains, filter cutoffs, reference and feedback "
                        "switch (checked, applied at a tick boundary, logged); implies --live")
    p.add_argument("--live-wait", type=float, default=0.0, metavar="S",
                   help="wait up to S s for a client to subscribe to /live/state before the run starts")


def live_options(args: argparse.Namespace):
    """The LiveOptions the command line asks for, or None (no --live, no --live-tune)."""
    from rig.cli import UserError
    from rig.session.live import LiveOptions, parse_address
    text = args.live
    if text is None and not args.live_tune:
        return None
    try:
        host, port = parse_address(text if text is not None else "127.0.0.1:8765")
    except ValueError as exc:
        raise UserError(f"command line: {exc}") from None
    if not (args.live_wait >= 0 and args.live_wait < 1e6):
        raise UserError("command line: --live-wait: must be a number of seconds >= 0")
    return LiveOptions(host=host, port=port, tune=args.live_tune, wait=args.live_wait)


def cli_settings(args: argparse.Namespace) -> dict[str, object]:
    """The ``--set`` overrides, dotted path → value (recorded in sessions as ``set``)."""
    from rig.cli import UserError
    from rig.config.overrides import OverrideError, parse_assignments
    try:
        return parse_assignments(getattr(args, "settings", None) or [])
    except OverrideError as exc:
        raise UserError(f"--set {exc}") from None


def config_source(cfg: RigConfig) -> str:
    """Which config directory a run used, in words (for the summary and the report)."""
    from rig.configs import CONFIG_DIR
    if cfg.config_dir.resolve() == CONFIG_DIR:
        return f"{cfg.config_dir} (the packaged defaults)"
    return str(cfg.config_dir)


def plant_line(cfg: RigConfig) -> str:
    """Which plant the model used, in words: an identified plant.yaml (path, hash, values) or rig.yaml's own."""
    src = cfg.plant_source
    if src is None:
        return f"model plant: rig.yaml's (a1={cfg.plant.stiffness:.6g}, a2={cfg.plant.damping:.6g}, b0={cfg.plant.gain:.6g})"
    given = ", ".join(f"{k}={v:g} ({src.given_from[k]})" for k, v in src.given.items() if k in ("Ra", "Ki"))
    return f"model plant: identified, from {src.summary()}; given {given}"


def add_stability_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--allow-unstable", action="store_true",
                   help="run even if the model of the sampled closed loop (rig.analysis.margins) has a pole "
                        "outside the unit circle (default: refuse, exit 2)")


def check_stable(cfg: RigConfig, args: argparse.Namespace) -> None:
    """Refuse a config whose closed loop the model calls unstable, unless --allow-unstable."""
    if getattr(args, "allow_unstable", False):
        return
    problem = stability_problem(cfg)
    if problem:
        raise ConfigError(str(cfg.config_dir / "control.yaml"), *problem)


def cli_overrides(args: argparse.Namespace) -> dict[str, dict]:
    """The control-section changes the command line asks for (recorded in sessions)."""
    loop: dict = {}
    sensing: dict = {}
    if getattr(args, "clock", None):
        loop["clock"] = args.clock
    if getattr(args, "duration", None) is not None:
        loop["duration"] = args.duration
    if getattr(args, "sensing", None):
        sensing["scheme"] = args.sensing
    out: dict = {k: v for k, v in (("loop", loop), ("sensing", sensing)) if v}
    if getattr(args, "band", None) is not None:         # rig identify --band
        out["identify"] = {"band_hz": list(args.band)}
    if getattr(args, "hardware", None):
        out["hardware"] = args.hardware
    return out


def resolve_config(args: argparse.Namespace) -> RigConfig:
    from rig.cli import UserError
    from rig.config.overrides import OverrideError
    try:
        cfg = load_config(args.config, overrides=cli_settings(args) or None)
    except OverrideError as exc:
        raise UserError(f"--set {exc}") from None
    changes = cli_overrides(args)
    try:
        cfg = cfg.replace(**changes) if changes else cfg
    except ValueError as exc:
        raise UserError(f"command line: {exc}") from None
    check_stable(cfg, args)
    return cfg
