"""The open-loop law of `rig identify`: the command of tick k is the excitation's sample k.

It stands in for ControlLaw in the ControlLoop (same attributes the loop and recorder read), so
an identification run is an ordinary run - the same bring-up, safety checks (angle limit, drive
status, applied-voltage check) and session log - with feedback and feed-forward off: θ_d is the
hanging rest (0), and the command is the excitation, clamped to its voltage limit
(control.yaml identify.voltage_limit, at most safety.voltage_limit).
"""
from __future__ import annotations

import math

from rig.config.load import RigConfig
from rig.control.law import hold_prediction


class ExcitationLaw:
    """Plays ``inputs`` (V, or the profile's command unit) one sample a tick, then holds 0."""

    observer = None                     # no model-based sensing: the loop need not report commands

    def __init__(self, cfg: RigConfig, inputs: list[float], scheme: str, voltage_limit: float | None = None) -> None:
        self.period = cfg.control.loop.period
        self.scheme = scheme
        self.inputs = inputs
        # the excitation's own limit (control.yaml identify.voltage_limit), never above the safety one
        safety = cfg.control.safety.voltage_limit
        self.voltage_limit = safety if voltage_limit is None else min(voltage_limit, safety)
        self.gains = (0.0, 0.0)
        self.trajectory = None
        self._raw_prev = self._raw_last = math.nan
        self.raw = self.theta_d = self.sensed = self.velocity = self.error = math.nan
        self.v_d = self.v_a = 0.0
        self.clamped = False

    def reference(self, k: int) -> float:
        self.theta_d = 0.0
        return 0.0

    def hold(self) -> float:
        return hold_prediction(self._raw_last, self._raw_prev)

    def update(self, k: int, raw: float) -> float:
        """Tick k: the excitation's sample k, clamped like ControlLaw's command."""
        self._raw_prev, self._raw_last = self._raw_last, raw
        u = self.inputs[k] if k < len(self.inputs) else 0.0
        vlim = self.voltage_limit
        self.clamped = not -vlim <= u <= vlim
        v_a = vlim if u > vlim else -vlim if u < -vlim else u
        self.raw = self.sensed = raw
        self.velocity = 0.0
        self.error = -raw
        self.v_a = v_a
        return v_a

    def commanded(self, v_a: float) -> None:
        """Nothing to tell: no observer."""
