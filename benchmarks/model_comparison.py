"""Closed-loop tracking with the Table 1 model, the identified model and the true model (issue 25).

For each plant (drawn as benchmarks/identify_accuracy.py draws them: every Table 1 parameter
within ±30 %, Coulomb friction c in [0, 0.2·b0·max|V_d|]), in lockstep on the embedded device
with the encoder's quantisation on:

1. ``rig identify --clock sim --set sim.plant.*=<the plant>`` with the plant's own Ra and Ki as the
   datasheet values (``--given``), so plant.yaml's derived set is a full model;
2. ``rig run --clock sim --sensing foh`` three times, the simulator always the drawn plant
   (``sim.plant.*``, friction included), the rig's model (``plant.*``: the feed-forward of eq. 9
   and the stability check) in turn Table 1, the identified set and the true set. The gains stay
   control.yaml's unless ``--redesign`` (then each model's own LQR gains, Bryson weights of
   control.yaml, as `rig gains` designs them).

The model has no friction term, so the true model still leaves the friction's error: what is
compared is how much of the Table 1 model's excess error the identified model removes. Prints a
markdown table (docs/identify.md):

    .venv/bin/python benchmarks/model_comparison.py [--seeds 1 2 3] [--duration 10] [--id-duration 16]
                                                    [--boot 4] [--redesign]
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib.util
import io
import os
import sys
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np
import yaml

from rig.plant import PendulumParams


def _accuracy_module():
    """benchmarks/identify_accuracy.py, whose draw of the plants this shares (benchmarks/ is no package)."""
    spec = importlib.util.spec_from_file_location("identify_accuracy", Path(__file__).with_name("identify_accuracy.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


draw = _accuracy_module().draw

FIELDS = ("m", "l", "J", "Ra", "Kb", "Ki", "b")


class Tracking(NamedTuple):
    """Steady-state peak-to-peak tracking error, % of the reference's peak-to-peak."""

    encoder: float
    true: float
    clamp_ticks: int


def sim_settings(params: PendulumParams, c: float) -> list[str]:
    """``--set`` values putting the drawn plant, friction torque c·J included, into the simulator only."""
    sets = [f"sim.plant.{k}={getattr(params, k)!r}" for k in FIELDS]
    return sets + [f"sim.plant.coulomb={c * params.J!r}"]


def model_settings(params: PendulumParams | None) -> list[str]:
    """``--set`` values making ``params`` the rig's model (None: rig.yaml's Table 1)."""
    return [] if params is None else [f"plant.{k}={getattr(params, k)!r}" for k in FIELDS]


def _argv(command: str, sets: list[str], *rest: str) -> list[str]:
    return [command, *rest] + [a for s in sets for a in ("--set", s)]


def identified_params(params: PendulumParams, c: float, out: Path, duration: float, boot: int,
                      seed: int = 0) -> tuple[PendulumParams, dict]:
    """``rig identify`` on the simulated plant; the model plant.yaml's derived set describes."""
    from rig.cli import main
    argv = _argv("identify", sim_settings(params, c), "--clock", "sim", "--duration", repr(duration),
                 "--boot", str(boot), "--seed", str(seed), "--quiet", "--out", str(out),
                 "--given", f"Ra={params.Ra!r}", "--given", f"Ki={params.Ki!r}")
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        code = main(argv)
    if code != 0:
        raise SystemExit(f"rig identify exited {code}")
    doc = yaml.safe_load((out / "plant.yaml").read_text())
    d = doc["derived"]
    base = PendulumParams()
    # only the combinations a1, a2, b0 enter the model; m·l is split keeping Table 1's l
    model = PendulumParams(m=d["ml"] / base.l, l=base.l, g=base.g, J=d["J"], Ra=d["Ra"], Kb=d["Kb"],
                           Ki=d["Ki"], b=d["b"])
    return model, doc


def redesigned_gains(model: PendulumParams) -> list[str]:
    """``controller.gains`` of `rig gains`' LQR design (control.yaml's Bryson weights) on ``model``."""
    from rig.config.load import load_config
    from rig.control.model import lqr_gains
    cfg = load_config()
    cc, period = cfg.control.controller, cfg.control.loop.period
    k = lqr_gains(model, period, 1.0 / cc.max_angle_error ** 2, 1.0 / cc.max_velocity_error ** 2,
                  1.0 / cc.max_feedback_voltage ** 2)
    return [f"controller.gains=[{float(k[0])!r}, {float(k[1])!r}]"]


def tracking(params: PendulumParams, c: float, model: PendulumParams | None, duration: float,
             redesign: bool = False, extra: tuple[str, ...] = ()) -> Tracking:
    """``rig run --clock sim --sensing foh`` on the drawn plant with ``model`` as the rig's model:
    the command's own set-up (its parser, config resolution, stability check and run)."""
    from rig.analysis.stats import steady_state
    from rig.cli import parse
    from rig.commands.common import check_stable, resolve_config
    from rig.commands.run import execute
    sets = sim_settings(params, c) + model_settings(model) + list(extra)
    if redesign:
        sets += redesigned_gains(model if model is not None else PendulumParams())
    args = parse(_argv("run", sets, "--clock", "sim", "--sensing", "foh", "--duration", repr(duration),
                       "--no-log", "--quiet"))
    cfg = resolve_config(args)
    check_stable(cfg, args)
    with contextlib.redirect_stderr(io.StringIO()):
        result = execute(cfg, None, True, None)
    if result.exit_code != 0:
        raise SystemExit(f"rig run stopped: {result.reason}")
    lc, tr = cfg.control.loop, cfg.control.trajectory
    st = steady_state(result.records, lc.settle_time, tr.frequency, lc.period, tr.amplitude)
    v_a = np.asarray(result.records.columns["v_a"][:result.records.n])
    clamp = int(np.count_nonzero(np.abs(v_a) >= cfg.control.safety.voltage_limit))
    return Tracking(st.encoder.pp_percent, st.true.pp_percent, clamp)


# Relative changes of the model's J (so of a1, a2 and b0 together) each figure is averaged over.
# One run's peak-to-peak is a maximum over a quantised, clamping loop: with plant 2's true model,
# J × (1 − 1e-4) moved it −10 % vs the encoder, J × (1 + 1e-3) −32 % vs true θ. Models this close
# are one model for identification (whose errors are ~1e-3), so the mean over these is the figure.
JITTER = (0.0, -2e-4, -1e-4, 1e-4, 2e-4)


def jittered(model: PendulumParams | None, d: float) -> PendulumParams | None:
    """``model`` (None: Table 1) with J × (1 + d); d = 0 leaves it as it is."""
    if d == 0.0:
        return model
    base = model if model is not None else PendulumParams()
    return dataclasses.replace(base, J=base.J * (1.0 + d))


def compare(seed: int, duration: float, id_duration: float, boot: int, work: Path,
            redesign: bool = False, jitter: int = len(JITTER)) -> dict:
    """One plant: its identification and, for each model, the closed-loop runs over ``jitter`` of JITTER."""
    params, c = draw(seed)
    identified, doc = identified_params(params, c, work / f"id{seed}", id_duration, boot)
    runs = {name: [tracking(params, c, jittered(model, d), duration, redesign) for d in JITTER[:jitter]]
            for name, model in (("table1", None), ("identified", identified), ("true", params))}
    return {"seed": seed, "params": params, "c": c, "identified": doc["identified"], "runs": runs}


def mean(runs: list[Tracking], reading: str) -> float:
    return float(np.mean([getattr(t, reading) for t in runs]))


def _cell(runs: list[Tracking], reading: str) -> str:
    x = [getattr(t, reading) for t in runs]
    return f"{np.mean(x):.4f} ({min(x):.3f}–{max(x):.3f})" if len(x) > 1 else f"{x[0]:.4f}"


def _rel(x: float, ref: float) -> str:
    return f"{100.0 * (x - ref) / ref:+.2f} %"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--duration", type=float, default=10.0, help="s of each closed-loop run (default 10)")
    ap.add_argument("--id-duration", type=float, default=16.0, help="s of excitation (default 16)")
    ap.add_argument("--boot", type=int, default=4, help="bootstrap replicates of rig identify (default 4)")
    ap.add_argument("--redesign", action="store_true", help="each model's own LQR gains, not control.yaml's")
    ap.add_argument("--jitter", type=int, default=len(JITTER), choices=range(1, len(JITTER) + 1),
                    help=f"runs per model, J × (1 + d) for the first N of d = {JITTER} (default all)")
    args = ap.parse_args()
    print(f"closed-loop foh, {args.duration:g} s lockstep runs; each cell the mean (min–max) over {args.jitter} runs "
          f"with the model's J × (1 + d), d in {JITTER[:args.jitter]}; gains: "
          + ("each model's own LQR design" if args.redesign else "control.yaml's"))
    print()
    print("| plant (seed) | a1, a2, b0, c true | identified | model | pp vs encoder (%) | pp vs true θ (%) "
          "| vs true model (encoder / true θ) | ticks at the voltage limit |")
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        cwd = os.getcwd()
        os.chdir(tmp)                          # rig identify's session goes to ./sessions
        try:
            for seed in args.seeds:
                r = compare(seed, args.duration, args.id_duration, args.boot, Path(tmp), args.redesign, args.jitter)
                p, ident, runs = r["params"], r["identified"], r["runs"]
                true_s = f"{p.stiffness:.3f}, {p.damping:.4f}, {p.gain:.3f}, {r['c']:.3f}"
                id_s = f"{ident['a1']:.3f}, {ident['a2']:.4f}, {ident['b0']:.3f}, {ident['coulomb']:.3f}"
                ref = runs["true"]
                for i, (name, t) in enumerate(runs.items()):
                    cells = (f"{seed}", true_s, id_s) if i == 0 else ("", "", "")
                    vs = "—" if name == "true" else (f"{_rel(mean(t, 'encoder'), mean(ref, 'encoder'))} / "
                                                     f"{_rel(mean(t, 'true'), mean(ref, 'true'))}")
                    clamp = f"{np.mean([x.clamp_ticks for x in t]):.0f}"
                    print(f"| {' | '.join(cells)} | {name} | {_cell(t, 'encoder')} | {_cell(t, 'true')} | {vs} "
                          f"| {clamp} |", flush=True)
        finally:
            os.chdir(cwd)
    return 0


if __name__ == "__main__":
    sys.exit(main())
