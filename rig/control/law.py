"""The controller of one tick: sensing stage, eq. 9 feed-forward, eq. 10 feedback, clamp.

It knows nothing of buses or devices: it takes the encoder angle of tick k (or None when no
valid sample arrived) and returns the command to hold over [kT, (k+1)T]. Intermediate values
are left on the object for the recorder, so the 1 kHz path builds no tuple or dict per tick.
"""
from __future__ import annotations

import math
from math import cos as _cos, sin as _sin

from rig.config.load import RigConfig
from rig.control.model import Trajectory
from rig.sensing import StateSensing, VelocityEstimator, make_sensing


def hold_prediction(last: float, prev: float) -> float:
    """The rule for a tick without a valid sample: the FOH prediction from the last two angles
    used, 2·x[k−1] − x[k−2]; the last one alone after one; 0 before any (NaN: none yet)."""
    if last != last:
        return 0.0
    if prev != prev:
        return last
    return 2.0 * last - prev


class ControlLaw:
    _friction_v = 0.0     # V: c/b0 of the friction feed-forward (controller.friction_feedforward)

    def __init__(self, cfg: RigConfig) -> None:
        c = cfg.control
        self.period = T = c.loop.period
        self.scheme = c.sensing.scheme
        self.sensing = make_sensing(self.scheme, T, c.sensing.sensing_config(),
                                    resolution=cfg.rad_per_count, plant=cfg.plant,
                                    options=c.sensing.scheme_options())
        self.velocity_estimator = VelocityEstimator(T, c.sensing.velocity_config())
        # a model-based scheme estimates θ̇ itself and wants V_a
        self.observer = self.sensing if isinstance(self.sensing, StateSensing) else None
        # at most 29 instance attributes: CPython 3.11 keeps them inline (the per-tick loads
        # specialised) only up to that many
        self.trajectory = c.trajectory   # (the setter folds eq. 7's constants)
        # eq. 9 with its constants folded once, in the same float order as model.feedforward
        p = cfg.plant
        self._damping, self._stiffness, self._gain = p.damping, p.stiffness, p.gain
        self.gains = c.controller.gains if c.controller.feedback else (0.0, 0.0)
        self.feedforward_on = c.controller.feedforward
        if c.controller.friction_feedforward and p.coulomb > 0.0:
            # eq. 9's optional friction term c·sign(θ̇_d)/b0 (V); only set when on, so the law of
            # a frictionless model keeps its 29 inline attributes (the class default 0.0 is read)
            self._friction_v = p.friction / self._gain
        self.t_ref_offset = 0.5 * T if c.controller.feedforward_at == "mid" else 0.0
        self.voltage_limit = c.safety.voltage_limit
        self.started = False
        self._raw_prev = self._raw_last = math.nan
        # the last tick's values, read by the recorder
        self.raw = self.theta_d = self.sensed = self.velocity = self.error = math.nan
        self.v_d = self.v_a = 0.0
        self.clamped = False

    @property
    def trajectory(self):
        return self._trajectory

    @trajectory.setter
    def trajectory(self, traj) -> None:
        """A new reference (at start, or retuned online): eq. 7's constants folded again, in the same
        float order as Trajectory.at (so the floats are the same to the last bit); any other kind of
        trajectory is asked through its own ``at``."""
        self._trajectory = traj
        self._exact_eq7 = type(traj) is Trajectory
        if self._exact_eq7:
            w = 2.0 * math.pi * traj.frequency
            self._w, self._a, self._aw, self._naww = w, traj.amplitude, traj.amplitude * w, \
                -traj.amplitude * w * w

    def reference(self, k: int) -> float:
        """θ_d at the sample instant of tick k (what the error is measured against)."""
        if self._exact_eq7:
            self.theta_d = th_d = self._a * _sin(self._w * (k * self.period))
            return th_d
        self.theta_d = self.trajectory.at(k * self.period)[0]
        return self.theta_d

    def hold(self) -> float:
        """The angle to use when tick k has no valid sample (see :func:`hold_prediction`)."""
        return hold_prediction(self._raw_last, self._raw_prev)

    def update(self, k: int, raw: float) -> float:
        """Tick k with encoder angle ``raw``: the clamped command V_a."""
        t = k * self.period
        th_d = self.theta_d
        if self.t_ref_offset:
            t = t + self.t_ref_offset
        if self._exact_eq7:                  # Trajectory.at(t), inline
            wt = self._w * t
            s = _sin(wt)
            th_r, thd_r, thdd_r = self._a * s, self._aw * _cos(wt), self._naww * s
        else:
            th_r, thd_r, thdd_r = self.trajectory.at(t)
        sensing = self.sensing
        if not self.started:
            sensing.reset(raw, th_r)
            self.velocity_estimator.reset(raw, 0.0, th_r, thd_r)
            self.started = True
        self._raw_prev, self._raw_last = self._raw_last, raw
        sensed = sensing.update(raw, th_r)
        vel = self.velocity_estimator.update(sensed, th_r, thd_r) if self.observer is None \
            else self.observer.velocity
        # eq. 9, model.feedforward inline
        if self.feedforward_on:
            v_d = (thdd_r + self._damping * thd_r + self._stiffness * th_r) / self._gain
            fv = self._friction_v
            if fv:
                v_d = v_d + fv if thd_r > 0.0 else v_d - fv if thd_r < 0.0 else v_d
        else:
            v_d = 0.0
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
