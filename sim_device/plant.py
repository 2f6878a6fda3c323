"""Physics of the motor-pendulum (paper eq. 8, Table 1), integrated exactly between events.
The parameters (``PendulumParams``) live in the neutral package rig.plant, shared with the rig.

The linear model is advanced with its closed-form 2×2 matrix exponential under a held
armature voltage, so any step length is exact (no Euler error at 1 ms). The optional
nonlinear model (sin θ gravity term) uses fixed-step RK4 at ≤ 0.1 ms sub-steps.
"""
from __future__ import annotations

import math

from rig.plant import PendulumParams, zoh_transition
from rig.sim_device.friction import FrictionPlant


class LinearPlant:
    """x' = A x + B V with x = (θ, θ̇), stepped by the exact transition for a held V."""

    def __init__(self, params: PendulumParams) -> None:
        self.params = params
        self.a, self.c, self.bg = params.stiffness, params.damping, params.gain
        #: dt → (p11, p12, p21, p22, g1, g2), the transitions computed so far. Lockstep steps are
        #: k·T − (k−1)·T: a dozen distinct floats near T, so a small table computes each transition
        #: once (a real-clock run's dts differ every time: the table stops growing at CACHE_SIZE and
        #: they are computed afresh). Public for a caller that steps the plant inline, as ``step``
        #: does (the simulator's lockstep SYNC path, sparing a call a tick): it looks ``dt`` up here
        #: and calls :meth:`coefficients` on a miss. Only ``coefficients`` writes it.
        self.transitions: dict[float, tuple[float, ...]] = {}

    CACHE_SIZE = 256

    def coefficients(self, dt: float) -> tuple[float, ...]:
        """(p11, p12, p21, p22, g1, g2) of the exact transition over ``dt``, kept in ``transitions``."""
        cached = self.transitions.get(dt)
        if cached is not None:
            return cached
        coefficients = zoh_transition(self.a, self.c, self.bg, dt)
        if len(self.transitions) < self.CACHE_SIZE:
            self.transitions[dt] = coefficients
        return coefficients

    def transition(self, dt: float) -> tuple[tuple[float, float, float, float], tuple[float, float]]:
        """The exact ZOH discretisation over ``dt``: Φ (row-major p11, p12, p21, p22) and Γ."""
        p11, p12, p21, p22, g1, g2 = self.coefficients(dt)
        return (p11, p12, p21, p22), (g1, g2)

    def step(self, theta: float, omega: float, voltage: float, dt: float) -> tuple[float, float]:
        if dt <= 0.0:
            return theta, omega
        coefficients = self.transitions.get(dt)
        p11, p12, p21, p22, g1, g2 = coefficients if coefficients is not None else self.coefficients(dt)
        return (p11 * theta + p12 * omega + g1 * voltage,
                p21 * theta + p22 * omega + g2 * voltage)


class NonlinearPlant:
    """θ̈ = −(mgl/2J)·sin θ − c·θ̇ + B·V, RK4 with sub-steps of at most ``max_substep``."""

    def __init__(self, params: PendulumParams, max_substep: float = 1e-4) -> None:
        self.params = params
        self.a, self.c, self.bg = params.stiffness, params.damping, params.gain
        self.max_substep = max_substep

    def _f(self, th: float, om: float, v: float) -> tuple[float, float]:
        return om, -self.a * math.sin(th) - self.c * om + self.bg * v

    def step(self, theta: float, omega: float, voltage: float, dt: float) -> tuple[float, float]:
        if dt <= 0.0:
            return theta, omega
        n = max(1, math.ceil(dt / self.max_substep - 1e-9))
        h = dt / n
        f = self._f
        for _ in range(n):
            k1t, k1o = f(theta, omega, voltage)
            k2t, k2o = f(theta + 0.5 * h * k1t, omega + 0.5 * h * k1o, voltage)
            k3t, k3o = f(theta + 0.5 * h * k2t, omega + 0.5 * h * k2o, voltage)
            k4t, k4o = f(theta + h * k3t, omega + h * k3o, voltage)
            theta += h / 6.0 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
            omega += h / 6.0 * (k1o + 2.0 * k2o + 2.0 * k3o + k4o)
        return theta, omega


def make_plant(params: PendulumParams, nonlinear: bool = False,
               coulomb: float = 0.0) -> LinearPlant | NonlinearPlant | FrictionPlant:
    """The simulated plant; ``coulomb`` (friction torque, N·m) > 0 gives the exact friction
    integration, which is linear-only (RK4 would smear each reversal over a sub-step)."""
    if coulomb > 0.0:
        if nonlinear:
            raise ValueError("sim.plant.coulomb: friction is simulated on the linear plant only "
                             "(set sim.nonlinear: false)")
        return FrictionPlant.from_params(params, coulomb)
    return NonlinearPlant(params) if nonlinear else LinearPlant(params)
