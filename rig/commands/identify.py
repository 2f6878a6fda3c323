"""``rig identify``: excite the plant open loop around the hanging rest, fit a1, a2, b0 and the
Coulomb friction (rig.analysis.identify), write DIR/plant.yaml and DIR/identify.md.

The excitation runs as an ordinary session (every safety check on, logged): feedback and
feed-forward off, the excitation as the command (rig.control.excitation). Its amplitude is found
on the plant: unlogged trial runs from a small start, raised until the motion reaches the window
below the angle limit. The band, the voltage and angle limits and the start are control.yaml's
``identify`` section (rig.config.schema.IdentifyConfig); the excitation is always open loop.
``--nonlinear`` fits the gravity term −a1 sin θ. ``--from SESSION.mcap`` refits a logged excitation: the same samples give
the same numbers (the bootstrap's seed is fixed).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from rig.output import check_folder, make_folder, write_bytes
from rig.commands.common import add_run_arguments, cli_overrides, cli_settings, resolve_config

DEFAULT_DURATION = 16.0        # s: issue 25's property test identifies from ≤ 20 s
# the band, the voltage and angle limits and the start amplitude: control.yaml's identify section


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_run_arguments(p)
    from rig.analysis.identify import EXCITATIONS
    p.add_argument("--excitation", choices=EXCITATIONS, default="chirp", help="input shape (default chirp)")
    p.add_argument("--band", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="excitation band, Hz: sets identify.band_hz (control.yaml; default 0.2 3.0)")
    p.add_argument("--nonlinear", action="store_true",
                   help="fit the gravity term −a1 sin θ instead of −a1 θ (large swings; RK4-integrated)")
    p.add_argument("--seed", type=int, default=0, help="seed of the prbs/steps sequence and the bootstrap")
    p.add_argument("--boot", type=int, default=20, metavar="N", help="bootstrap replicates (default 20)")
    p.add_argument("--given", action="append", default=[], metavar="NAME=VALUE",
                   help="a datasheet value for the derived physical set: two of Ra, Ki, J (voltage mode)")
    p.add_argument("--from", dest="source", type=Path, default=None, metavar="SESSION.mcap",
                   help="refit a logged excitation instead of running one")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="write DIR/plant.yaml and DIR/identify.md")
    p.add_argument("--force", action="store_true", help="with --out: replace the files of an existing DIR")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def _given(items: list[str]) -> dict[str, float]:
    from rig.cli import UserError
    out: dict[str, float] = {}
    for item in items:
        name, eq, text = item.partition("=")
        try:
            value = float(text) if eq else math.nan
        except ValueError:
            value = math.nan
        if not name or not math.isfinite(value):
            raise UserError(f"--given {item}: expected NAME=NUMBER, e.g. Ra=3.4")
        out[name] = value
    return out


def _say(args: argparse.Namespace, text: str) -> None:
    if not args.quiet:
        print(text, file=sys.stderr, flush=True)


def _excite(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray, float, str, dict[str, Any]]:
    """Run the trials and the logged excitation: (angle, command, period, mode, what was run)."""
    from rig.analysis.identify import adapt_amplitude, excitation
    from rig.cli import UserError
    from rig.commands.run import close_session, execute, open_session
    from rig.control.excitation import ExcitationLaw
    from rig.session.writer import default_session_path
    from rig.startup import deferred_signals

    if args.duration is None:
        args.duration = DEFAULT_DURATION
    cfg = resolve_config(args)
    c = cfg.control
    period, rpc = c.loop.period, cfg.rad_per_count
    ident = c.identify
    try:
        shape = excitation(args.excitation, c.loop.duration, period, 1.0, tuple(ident.band_hz), args.seed)
    except ValueError as exc:
        raise UserError(f"control.yaml identify: {exc}") from None
    limit_v = ident.peak_voltage(c.safety)
    limit_rad = ident.angle_margin * c.safety.angle_limit
    # floor or round, the true angle lies within one count of the encoder's: one count in reserve
    max_counts = limit_rad / rpc - 1.0
    min_counts = max(ident.min_counts, 0.5 * limit_rad / rpc)
    if not min_counts < max_counts:
        raise UserError(f"control.yaml identify.min_counts: {ident.min_counts:g} counts do not fit below the "
                        f"angle window of {max_counts:.0f} counts (identify.angle_margin × safety.angle_limit, less "
                        f"one count)", code=1)
    mode = _mode(cfg)
    scheme = f"identify-{args.excitation}-{mode}"

    def peak_counts(amplitude: float) -> float:
        result = execute(cfg, args.iface, True, None,
                         law=ExcitationLaw(cfg, (amplitude * shape).tolist(), scheme, limit_v))
        raw = result.records.columns["theta_raw"][:result.records.n]
        if result.exit_code != 0:
            if "angle" in result.reason:
                return math.inf             # past the angle limit: far too large
            raise UserError(f"identify: the trial at {amplitude:.3g} V stopped: {result.reason}", code=1)
        # from the encoder's zero, as the safety stop and the limit measure it (the rest is there)
        counts = float(np.nanmax(np.abs(raw))) / rpc
        _say(args, f"identify: trial {amplitude:.3g} V → {counts:.0f} counts (window {min_counts:.0f}..{max_counts:.0f})")
        return counts

    try:
        amplitude, trials = adapt_amplitude(peak_counts, ident.start_amplitude, limit_v, min_counts, max_counts)
    except ValueError as exc:
        raise UserError(str(exc), code=1) from None
    writer = None
    try:
        with deferred_signals():
            writer = open_session(cfg, default_session_path(scheme), args.iface, cli_overrides(args),
                                  settings=cli_settings(args))
        law = ExcitationLaw(cfg, (amplitude * shape).tolist(), scheme, limit_v)
        result = execute(cfg, args.iface, args.quiet, writer, law=law)
    finally:
        line = close_session(writer) if writer is not None else None
    if line:
        _say(args, line)
    if result.exit_code != 0:
        raise UserError(f"identify: the excitation stopped: {result.reason}", code=1)
    n = result.records.n
    cols = result.records.columns
    if not np.all(np.isfinite(cols["theta_raw"][:n])):
        raise UserError("identify: the excitation has ticks without an encoder sample; cannot fit it", code=1)
    peak = float(np.max(np.abs(cols["theta_raw"][:n])))
    if peak + rpc > limit_rad:       # a real clock's run need not repeat its trial exactly
        raise UserError(f"identify: the excitation reached {peak:.4g} rad, past the limit {limit_rad:.4g} rad "
                        f"(identify.angle_margin × safety.angle_limit); its session is not fitted", code=1)
    run = {"excitation": args.excitation, "amplitude_v": amplitude, "band_hz": list(ident.band_hz),
           "voltage_limit_v": limit_v, "angle_limit_rad": limit_rad, "angle_margin": ident.angle_margin,
           "min_counts": ident.min_counts, "start_amplitude_v": ident.start_amplitude, "seed": args.seed,
           "trials": [[a, cnt] for a, cnt in trials], "clock": c.loop.clock, "loop": LOOP,
           "session": str(writer.path) if writer is not None and writer.path else None}
    _say(args, f"identify: excitation {LOOP}, peak {amplitude:.3g} V, {peak / rpc:.0f} counts")
    return cols["theta_raw"][:n].copy(), _input(cols["v_a"][:n], mode, cfg.plant.Ki, cfg.plant.Ra), period, mode, run


# how the excitation is applied: closed loop on low gains (issue 25's fallback) is not built
LOOP = "open loop (feedback and feed-forward off)"


def _mode(cfg: Any) -> str:
    """The profile's operation: ``torque`` for a current-regulated drive (cia402 drive.operation)."""
    drive = getattr(cfg.hardware_config, "drive", None)
    return "torque" if getattr(drive, "operation", "voltage") == "torque" else "voltage"


def _input(command: np.ndarray, mode: str, ki: float, ra: float) -> np.ndarray:
    """The fit's input u: the voltage, or in torque mode the torque (N·m) behind the profile's
    V-equivalent command (τ = command·Ki/Ra with the model's constants, as the profile converts)."""
    command = np.asarray(command, float)
    return command * (ki / ra) if mode == "torque" else command.copy()


def _from_session(path: Path) -> tuple[np.ndarray, np.ndarray, float, str, dict[str, Any], dict[str, float]]:
    from rig.cli import UserError
    from rig.session.reader import SessionError, load_session
    try:
        s = load_session(path)
    except (SessionError, OSError) as exc:
        raise UserError(str(exc) if isinstance(exc, SessionError) else f"{path}: cannot read ({exc.strerror or exc})") from None
    # the loop's start event names its law: ExcitationLaw's scheme is identify-<excitation>
    scheme = next((str(e["data"].get("scheme", "")) for e in s.events if e["kind"] == "start"), "")
    parts = scheme.split("-")
    if len(parts) != 3 or parts[0] != "identify" or parts[2] not in ("voltage", "torque"):
        raise UserError(f"{path}: not an identification session (its loop ran {scheme or 'no start event'!r})")
    _, excitation_kind, mode = parts
    period = float(s.loop["period"])
    y = np.asarray(s.ticks["theta_raw"], float)
    if not np.all(np.isfinite(y)):
        raise UserError(f"{path}: the session has ticks without an encoder sample; cannot refit")
    plant = s.config["plant"]
    u = _input(s.ticks["v_a"], mode, float(plant["Ki"]), float(plant["Ra"]))
    return y, u, period, mode, {"session": str(path), "excitation": excitation_kind}, \
        {k: float(plant[k]) for k in ("g", "Ki", "Kb", "Ra")}


# every file --out DIR receives (rig.analysis.identify_report names the report's)
OUTPUTS = ("plant.yaml", "identify.md", "identify_validation.png", "identify_residuals.png")


def main(args: argparse.Namespace) -> int:
    from rig.cli import UserError
    from rig.analysis.identify import derive_physical, identify
    from rig.analysis.identify_report import plant_yaml, write_report
    given = _given(args.given)
    if given and len(given) != 2:
        raise UserError(f"--given: voltage mode needs exactly two of Ra, Ki, J (got {len(given)})")
    inputs = (args.source,) if args.source is not None else ()
    if args.out is not None:          # refused before the excitation runs, by the one write rule
        check_folder(args.out, "--out", OUTPUTS, args.force, inputs)
    if args.source is not None:
        y, u, period, mode, run, model = _from_session(args.source)
    else:
        y, u, period, mode, run = _excite(args)
        p = resolve_config(args).plant
        model = {"g": p.g, "Ki": p.Ki, "Kb": p.Kb, "Ra": p.Ra}
    g = model["g"]
    # torque mode: the motor constants the profile converted the command with; the V-equivalent
    # model built from this plant.yaml needs them (rig.config_io.plant_source)
    conversion = {k: model[k] for k in ("Ki", "Kb", "Ra")} if mode == "torque" else None
    try:
        ident = identify(y, u, period, n_boot=args.boot, seed=args.seed, nonlinear=args.nonlinear)
        back_emf = conversion["Kb"] * conversion["Ki"] / conversion["Ra"] if conversion is not None else 0.0
        derived = derive_physical(ident.fit.model, mode, g, given, back_emf) if given or mode == "torque" \
            else None
    except ValueError as exc:
        raise UserError(str(exc)) from None
    run = {**run, "gravity": "−a1 sin θ (--nonlinear)" if args.nonlinear else "−a1 θ (linear)"}
    text = plant_yaml(ident, mode, derived, run, conversion)
    print(text, end="")
    if args.out is not None:
        make_folder(args.out)
        write_bytes(args.out / "plant.yaml", text.encode(), "--out", args.force, inputs)
        for name, data in write_report(ident, y, u, mode, derived, run).items():
            write_bytes(args.out / name, data, "--out", args.force, inputs)
        print(f"identify: wrote {args.out / 'plant.yaml'} and {args.out / 'identify.md'}", file=sys.stderr)
    return 0
