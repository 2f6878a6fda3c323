"""Coulomb friction on the linear motor-pendulum: θ̈ = −a θ − c θ̇ + B V − f·sign(θ̇), integrated exactly.

While θ̇ keeps one sign s the friction is a constant extra input, so the system is still linear
under a held voltage: it is eq. 8 driven by V − s·f/B, and the closed-form ZOH transition
(rig.plant.zoh_transition) advances it exactly over any interval. The only events are the
instants θ̇ reaches 0; each is found by root finding (Brent) on that same closed form of θ̇(t).
At θ̇ = 0 the pendulum sticks while the static forcing |B V − a θ| is at most the friction f (no
stiction beyond the kinetic level), and otherwise starts the other way.

Between two zeros of one phase's θ̇(t) = e^{−σt}(α cos ωd t + β sin ωd t) lie exactly π/ωd
(underdamped), and an overdamped phase has at most one zero: so a chunk shorter than π/ωd
contains a sign change exactly when θ̇ at its end has the other sign, and no zero is missed.
"""
from __future__ import annotations

import math
import sys
from typing import Sequence

from rig.plant import PendulumParams, zoh_transition

__all__ = ["FrictionPlant"]


class FrictionPlant:
    """The linear plant plus Coulomb friction ``friction`` (rad/s², i.e. friction torque / J)."""

    CACHE_SIZE = 256

    def __init__(self, stiffness: float, damping: float, gain: float, friction: float) -> None:
        if not gain > 0.0:
            raise ValueError("gain: the friction plant needs a positive input gain B")
        if not friction >= 0.0:
            raise ValueError("friction: must be ≥ 0 rad/s²")
        self.a, self.c, self.bg, self.f = stiffness, damping, gain, friction
        self._bias = friction / gain           # the friction as an input voltage: V − s·f/B
        s = 0.5 * damping
        delta = s * s - stiffness
        # chunks of half the zero spacing π/ωd: each holds at most one zero of a phase's θ̇
        self._chunk = 0.5 * math.pi / math.sqrt(-delta) if delta < 0.0 else math.inf
        self._cache: dict[float, tuple[float, ...]] = {}

    @classmethod
    def from_params(cls, params: PendulumParams, coulomb: float) -> "FrictionPlant":
        """The plant of eq. 8 with ``coulomb`` N·m of friction torque (f = coulomb / J)."""
        return cls(params.stiffness, params.damping, params.gain, coulomb / params.J)

    def _transition(self, dt: float) -> tuple[float, ...]:
        cached = self._cache.get(dt)
        if cached is not None:
            return cached
        coefficients = zoh_transition(self.a, self.c, self.bg, dt)
        if len(self._cache) < self.CACHE_SIZE:
            self._cache[dt] = coefficients
        return coefficients

    def step(self, theta: float, omega: float, voltage: float, dt: float) -> tuple[float, float]:
        """(θ, θ̇) after ``dt`` under the held ``voltage``, through every stop and reversal."""
        remaining = dt
        while remaining > 0.0:
            start_at_rest = omega == 0.0
            if start_at_rest:
                force = self.bg * voltage - self.a * theta
                if -self.f <= force <= self.f:
                    return theta, 0.0              # stuck until the voltage changes
                sign = 1.0 if force > 0.0 else -1.0
            else:
                sign = 1.0 if omega > 0.0 else -1.0
            v = voltage - sign * self._bias
            h = remaining if remaining <= self._chunk else self._chunk
            p11, p12, p21, p22, g1, g2 = self._transition(h)
            omega_end = p21 * theta + p22 * omega + g2 * v
            # from rest the phase's next zero of θ̇ is π/ωd away, beyond the chunk
            if omega_end * sign > 0.0 or start_at_rest:
                theta, omega = p11 * theta + p12 * omega + g1 * v, omega_end
                remaining -= h
                continue
            t_stop = self._zero_of_velocity(theta, omega, v, h)
            p11, p12, _, _, g1, _ = zoh_transition(self.a, self.c, self.bg, t_stop)
            theta, omega = p11 * theta + p12 * omega + g1 * v, 0.0
            remaining -= t_stop
        return theta, omega

    def _zero_of_velocity(self, theta: float, omega: float, v: float, h: float) -> float:
        """The instant in (0, h] at which θ̇ of the phase from (θ, θ̇) under input v reaches 0."""
        from scipy.optimize import brentq      # here: importing the simulator (a config check) needs no scipy
        a, c, bg = self.a, self.c, self.bg

        def velocity(t: float) -> float:
            _, _, p21, p22, _, g2 = zoh_transition(a, c, bg, t)
            return p21 * theta + p22 * omega + g2 * v

        return float(brentq(velocity, 0.0, h, xtol=1e-15, rtol=4.0 * sys.float_info.epsilon))

    def simulate(self, theta: float, omega: float, inputs: Sequence[float], dt: float) -> list[float]:
        """θ at the n sample instants k·dt, k = 0..n−1, from (θ, θ̇) at 0 with ``inputs[k]`` held over
        [k·dt, (k+1)·dt): the same integration as :meth:`step` (it runs every sample a phase stops
        or starts in), with the samples that stay inside one phase inlined - the model an
        output-error fit simulates hundreds of times."""
        p11, p12, p21, p22, g1, g2 = self._transition(dt)
        bias, step = self._bias, self.step
        out = [0.0] * len(inputs)
        for k, u in enumerate(inputs):
            out[k] = theta
            if omega > 0.0:
                v = u - bias
                w = p21 * theta + p22 * omega + g2 * v
                if w > 0.0:
                    theta, omega = p11 * theta + p12 * omega + g1 * v, w
                    continue
            elif omega < 0.0:
                v = u + bias
                w = p21 * theta + p22 * omega + g2 * v
                if w < 0.0:
                    theta, omega = p11 * theta + p12 * omega + g1 * v, w
                    continue
            theta, omega = step(theta, omega, u, dt)
        return out
