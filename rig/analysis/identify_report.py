"""`rig identify`'s outputs: plant.yaml (the numbers) and identify.md with its figures (PNG bytes).

Kept apart from the fit (rig.analysis.identify) so the fit imports no YAML writer or matplotlib.
"""
from __future__ import annotations

import io
from typing import Any

import numpy as np
import yaml

from rig.analysis.identify import PARAMETERS, TORQUE_UNITS, UNITS, Identification, fit_percent
from rig.analysis.plot_canvas import new_figure

DERIVED_UNITS = {"J": "kg m^2", "b": "N m s/rad", "ml": "kg m", "Ki": "N m/A", "Kb": "V s/rad", "Ra": "Ohm",
                 "friction_torque": "N m"}


def _units(mode: str) -> dict[str, str]:
    return UNITS | (TORQUE_UNITS if mode == "torque" else {})


def plant_yaml(ident: Identification, mode: str, derived: dict[str, float] | None, run: dict[str, Any],
               conversion: dict[str, float] | None = None) -> str:
    """The identified combinations with their standard errors, the validation fit, the input mode
    and - only when datasheet values were given - the derived physical set, marked as derived.
    ``conversion`` (torque mode): the motor constants the profile turned the V-equivalent command
    into torque with; part of what the identified a2 measured (the back-EMF it took out again)."""
    doc: dict[str, Any] = {
        "identified": ident.fit.model.as_dict(),
        "stderr": {k: ident.stderr[k] for k in PARAMETERS},
        "units": _units(mode),
        "fit_percent": round(ident.fit_percent, 3),
        "mode": mode,
        "initial_state": {"theta0": ident.fit.theta0, "omega0": ident.fit.omega0, "offset": ident.fit.offset},
        "samples": {"estimation": ident.n_estimation, "validation": len(ident.y_validation_hat), "period": ident.dt},
        "bootstrap": {"replicates": int(ident.replicates.shape[0])},
        "excitation": run,
    }
    if conversion is not None:
        doc["conversion"] = dict(conversion)
    if derived is not None:
        doc["derived"] = {"note": "derived from the identified combinations and the given values, not measured",
                          **derived}
    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def write_report(ident: Identification, y: np.ndarray, u: np.ndarray, mode: str,
                 derived: dict[str, float] | None, run: dict[str, Any]) -> dict[str, bytes]:
    """{file name: bytes}: identify.md and its two figures."""
    n0, dt = ident.n_estimation, ident.dt
    t = np.arange(len(y)) * dt
    measured, simulated = y[n0:], ident.y_validation_hat
    fig = new_figure(8.0, 3.2, 110, layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(t[n0:], measured, lw=0.8, label="measured (encoder)")
    ax.plot(t[n0:], simulated, lw=0.8, label=f"simulated, identified model (fit {ident.fit_percent:.1f} %)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("θ (rad)")
    ax.set_title("validation part (not fitted)")
    ax.legend(loc="upper right", fontsize=8)
    validation = _png(fig)
    fig = new_figure(8.0, 3.2, 110, layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(t[:n0], y[:n0] - ident.fit.y_hat, lw=0.6, label="estimation")
    ax.plot(t[n0:], measured - simulated, lw=0.6, label="validation")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("residual (rad)")
    ax.legend(loc="upper right", fontsize=8)
    residuals = _png(fig)
    units = _units(mode)
    m = ident.fit.model.as_dict()
    lines = ["# Identification", "",
             f"Model θ̈ = {'−a1 sin θ' if ident.nonlinear else '−a1 θ'} − a2 θ̇ + b0 u − c·sign(θ̇), u in {mode} mode; "
             f"output-error fit of "
             f"{n0} samples ({n0 * dt:g} s), validation on the last {len(measured)} samples.", "",
             f"Excitation: {run.get('excitation')}" + (f", {run['amplitude_v']:.3g} V peak" if 'amplitude_v' in run else "")
             + (f", {run['loop']}" if run.get('loop') else "")
             + (f", session {run['session']}" if run.get('session') else ""), "",
             f"Standard errors: {ident.replicates.shape[0]} bootstrap replicates, "
             + ("each the fitted angle re-quantised with the encoder's zero at a random fraction of a count "
                "(the residual is the quantisation's)" if ident.bootstrap == "quantisation"
                else "residuals resampled in 0.5 s blocks (the residual exceeds the quantisation's)") + ".", "",
             "| parameter | value | ± (bootstrap s.e.) | unit |", "|---|---|---|---|"]
    lines += [f"| {k if k != 'coulomb' else 'c (coulomb)'} | {m[k]:.6g} | {ident.stderr[k]:.2g} | {units[k]} |"
              for k in PARAMETERS]
    lines += ["", f"Validation fit (NRMSE, as MATLAB compare): **{ident.fit_percent:.2f} %**; "
              f"estimation part {fit_percent(y[:n0], ident.fit.y_hat):.2f} %.", ""]
    if derived is not None:
        lines += ["Derived physical set (from the combinations and the given values; not measured):", "",
                  "| quantity | value | unit |", "|---|---|---|"]
        lines += [f"| {k} | {v:.6g} | {DERIVED_UNITS.get(k, '')} |" for k, v in derived.items()]
        lines.append("")
    lines += ["![validation](identify_validation.png)", "", "![residuals](identify_residuals.png)", "",
              "To make this the model (feed-forward, `rig gains`, the stability check, kalman, the simulator's "
              "default physics): rig.yaml `plant: {from: <path of this folder>/plant.yaml}`, the path relative to "
              "rig.yaml" + ("" if derived is not None and "Ra" in derived else
                             ", with the motor's `Ra` and `Ki` beside it (else Table 1's are assumed)")
              + " (docs/identify.md).", ""]
    return {"identify.md": "\n".join(lines).encode(), "identify_validation.png": validation,
            "identify_residuals.png": residuals}
