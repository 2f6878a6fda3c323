"""The one stability rule: is the sampled closed loop of a control config stable?

Every caller asks here: the start-up check of ``rig run``/``rig experiment``/``rig sweep``
(``--allow-unstable`` skips it), and online tuning (rig.control.tuning.check_change, run by the
live server of rig/session/live.py). The model is rig.analysis.margins' (gains, period, low-pass,
differentiator, FOH lead, one-tick hold; kalman: its observer; edge: the ZOH loop it is checked
as). A scheme without a loop model (a plugin declaring no ``loop_stage``) cannot be checked, and
is not refused: the same answer at start-up and while tuning.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

from rig.analysis.margins import control_loop_model, has_loop_model
from rig.plant import PendulumParams
from rig.sensing import registry as sensing_registry

if TYPE_CHECKING:
    from rig.config.load import RigConfig
    from rig.config.schema import ControlFile

__all__ = ["loop_stability_problem", "stability_problem"]


def loop_stability_problem(control: "ControlFile", plant: PendulumParams,
                           resolution: float) -> tuple[str, str] | None:
    """(field, problem) if the loop of ``control`` on ``plant`` (encoder ``resolution`` rad per
    count) has a closed-loop pole on or outside the unit circle; None when stable or unmodelled."""
    sc = control.sensing
    spec = sensing_registry.get(sc.scheme)
    if not has_loop_model(spec):
        return None
    poles = control_loop_model(control, plant, resolution).closed_loop_poles()
    r = float(abs(poles).max())
    if math.isfinite(r) and r < 1.0:
        return None
    uses = spec.uses
    scheme = f"{sc.scheme}, checked as its {spec.checked_as} loop" if spec.checked_as else sc.scheme
    c = control
    parts = [scheme, f"K = [{c.controller.gains[0]:g}, {c.controller.gains[1]:g}]", f"T = {c.loop.period * 1e3:g} ms"]
    if uses("filter_cutoff_hz"):
        parts.append(f"filter_cutoff_hz {sc.filter_cutoff_hz:g}")
    for name in ("kalman_input_noise_v", "kalman_disturbance_rate_v", "velocity_cutoff_hz"):
        if uses(name):
            parts.append(f"{name} {getattr(sc, name):g}")
    if uses("foh_lead") and not spec.checked_as:
        parts.append(f"foh_lead {sc.foh_lead:g}")
    return "controller.gains", (f"the sampled closed loop is unstable: pole at |z| = {r:.4f} >= 1 "
                                f"({', '.join(parts)}); --allow-unstable runs it anyway")


def stability_problem(cfg: "RigConfig") -> tuple[str, str] | None:
    """:func:`loop_stability_problem` of a resolved config (its profile's encoder resolution)."""
    return loop_stability_problem(cfg.control, cfg.plant, cfg.rad_per_count)
