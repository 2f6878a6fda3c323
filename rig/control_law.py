"""The controller of one tick: sensing stage, eq. 9 feed-forward, eq. 10 feedback, clamp.

It knows nothing of buses or devices: it takes the encoder angle of tick k (or None when no
valid sample arrived) and returns the command to hold over [kT, (k+1)T]. Intermediate values
are left on the object for the recorder, so the 1 kHz path builds no tuple or dict per tick.
"""
from __future__ import annotations

import math

from .config import RigConfig
from .model import feedforward
from .sensing import StateSensing, VelocityEstimator, make_sensing


def hold_prediction(last: float, prev: float) -> float:
    """The rule for a tick without a valid sample: the FOH prediction from the last two angles
    used, 2·x[k−1] − x[k−2]; the last one alone after one; 0 before any (NaN: none yet)."""
    if last != last:
        return 0.0
    if prev != prev:
        return last
    return 2.0 * last - prev


class ControlLaw:
    def __init__(self, cfg: RigConfig) -> None:
        c = cfg.control
        self.period = T = c.loop.period
        self.scheme = c.sensing.scheme
        self.sensing = make_sensing(self.scheme, T, c.sensing.sensing_config(),
                                    resolution=cfg.rad_per_count, plant=cfg.plant)
        self.velocity_estimator = VelocityEstimator(T, c.sensing.velocity_config())
        # a model-based scheme estimates θ̇ itself and wants V_a
        self.observer = self.sensing if isinstance(self.sensing, StateSensing) else None
        self.trajectory, self.params = c.trajectory, cfg.plant
        self.gains = c.controller.gains if c.controller.feedback else (0.0, 0.0)
        self.feedforward_on = c.controller.feedforward
        self.t_ref_offset = 0.5 * T if c.controller.feedforward_at == "mid" else 0.0
        self.voltage_limit = c.safety.voltage_limit
        self.started = False
        self._raw_prev = self._raw_last = math.nan
        # the last tick's values, read by the recorder
        self.raw = self.theta_d = self.sensed = self.velocity = self.error = math.nan
        self.v_d = self.v_a = 0.0
        self.clamped = False

    def reference(self, k: int) -> float:
        """θ_d at the sample instant of tick k (what the error is measured against)."""
        self.theta_d = self.trajectory.at(k * self.period)[0]
        return self.theta_d

    def hold(self) -> float:
        """The angle to use when tick k has no valid sample (see :func:`hold_prediction`)."""
        return hold_prediction(self._raw_last, self._raw_prev)

    def update(self, k: int, raw: float) -> float:
        """Tick k with encoder angle ``raw``: the clamped command V_a."""
        t = k * self.period
        traj = self.trajectory
        th_d = self.theta_d
        if self.t_ref_offset:
            th_r, thd_r, thdd_r = traj.at(t + self.t_ref_offset)
        else:
            th_r, thd_r, thdd_r = traj.at(t)
        sensing = self.sensing
        if not self.started:
            sensing.reset(raw, th_r)
            self.velocity_estimator.reset(raw, 0.0, th_r, thd_r)
            self.started = True
        self._raw_prev, self._raw_last = self._raw_last, raw
        sensed = sensing.update(raw, th_r)
        vel = self.velocity_estimator.update(sensed, th_r, thd_r) if self.observer is None \
            else self.observer.velocity
        v_d = feedforward(self.params, th_r, thd_r, thdd_r) if self.feedforward_on else 0.0
        k1, k2 = self.gains
        v_a = v_d + k1 * (th_r - sensed) + k2 * (thd_r - vel)
        vlim = self.voltage_limit
        clamped = True
        if v_a > vlim:
            v_a = vlim
        elif v_a < -vlim:
            v_a = -vlim
        else:
            clamped = False
        self.raw, self.sensed, self.velocity, self.error = raw, sensed, vel, th_d - raw
        self.v_d, self.v_a, self.clamped = v_d, v_a, clamped
        return v_a

    def commanded(self, v_a: float) -> None:
        """Tell a model-based scheme the command that went out."""
        if self.observer is not None:
            self.observer.command(v_a)
