"""Physics of the motor-pendulum (paper eq. 8, Table 1), integrated exactly between events.

The linear model is advanced with its closed-form 2×2 matrix exponential under a held
armature voltage, so any step length is exact (no Euler error at 1 ms). The optional
nonlinear model (sin θ gravity term) uses fixed-step RK4 at ≤ 0.1 ms sub-steps.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

# Physical ranges of a bench motor-pendulum (SI units): wide enough for any lab rig of this kind,
# narrow enough that the model's arithmetic stays finite and a typo (a missing exponent, a value in
# the wrong unit) is caught. name → (low, high, inclusive low).
PARAM_RANGES: dict[str, tuple[float, float, bool]] = {
    "m": (1e-4, 100.0, False),      # kg
    "l": (1e-3, 10.0, False),       # m
    "g": (0.1, 100.0, False),       # m/s^2 (Earth 9.81; any planet-like value)
    "J": (1e-8, 10.0, False),       # kg m^2
    "Ra": (1e-3, 1e4, False),       # Ohm
    "Kb": (1e-5, 10.0, False),      # V s/rad
    "Ki": (1e-5, 10.0, False),      # N m/A
    "b": (0.0, 10.0, True),         # N m s/rad (0: frictionless bearing; back-emf still damps)
}
UNITS = {"m": "kg", "l": "m", "g": "m/s^2", "J": "kg m^2", "Ra": "Ohm", "Kb": "V s/rad", "Ki": "N m/A",
         "b": "N m s/rad"}


@dataclass(frozen=True)
class PendulumParams:
    """Table 1 of the paper."""

    m: float = 0.125
    l: float = 0.33
    g: float = 9.807
    J: float = 0.0042
    Ra: float = 3.4
    Kb: float = 0.0592
    Ki: float = 0.0592
    b: float = 0.0045

    def validate(self) -> None:
        for name, (lo, hi, closed) in PARAM_RANGES.items():
            v = getattr(self, name)
            ok = (lo <= v if closed else lo < v) and v <= hi
            if not ok:
                bracket = "[" if closed else "("
                raise ValueError(f"{name}: {v:g} {UNITS[name]} is outside the physical range "
                                 f"{bracket}{lo:g}, {hi:g}]")

    @property
    def stiffness(self) -> float:
        """mgl/(2J): the gravity term of A (rad/s² per rad)."""
        return self.m * self.g * self.l / (2.0 * self.J)

    @property
    def damping(self) -> float:
        """(b + Kb·Ki/Ra)/J: viscous plus back-emf damping (1/s)."""
        return (self.b + self.Kb * self.Ki / self.Ra) / self.J

    @property
    def gain(self) -> float:
        """Ki/(Ra·J): angular acceleration per armature volt."""
        return self.Ki / (self.Ra * self.J)

    def matrices(self) -> tuple[list[list[float]], list[float]]:
        """A and B̄ of eq. 8."""
        return [[0.0, 1.0], [-self.stiffness, -self.damping]], [0.0, self.gain]

    def current(self, voltage: float, velocity: float) -> float:
        """Armature current with the inductance neglected, as eq. 8 does."""
        return (voltage - self.Kb * velocity) / self.Ra


@dataclass(frozen=True)
class PlantOverride:
    """sim.yaml's optional ``plant:`` section: fields that make the *simulated* physics differ
    from rig.yaml's plant (which the rig's model uses), for model-mismatch studies."""

    m: float | None = None
    l: float | None = None
    g: float | None = None
    J: float | None = None
    Ra: float | None = None
    Kb: float | None = None
    Ki: float | None = None
    b: float | None = None

    def changes(self) -> dict[str, float]:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}

    def validate(self) -> None:
        dataclasses.replace(PendulumParams(), **self.changes()).validate()

    def apply(self, params: PendulumParams) -> PendulumParams:
        changes = self.changes()
        return dataclasses.replace(params, **changes) if changes else params


def params_from(data: dict[str, Any], source: str) -> PendulumParams:
    """rig.yaml's mapping → PendulumParams: its ``plant:`` section; beside it only ``hardware``
    (the device profile's name, checked where the profile is chosen)."""
    from rig.drivers.strict_config import ConfigError, load_dataclass, only_section, short
    hardware = data.get("hardware", "")
    if not isinstance(hardware, str):
        raise ConfigError(source, "hardware", f"expected a profile name, got {short(hardware)}")
    return load_dataclass(PendulumParams, only_section(data, "plant", source, ("hardware",)), source, "plant")


class LinearPlant:
    """x' = A x + B V with x = (θ, θ̇), stepped by the exact transition for a held V."""

    def __init__(self, params: PendulumParams) -> None:
        self.params = params
        self.a, self.c, self.bg = params.stiffness, params.damping, params.gain
        self._cache_dt = -1.0
        self._cache: tuple[float, ...] = ()

    def _transition(self, dt: float) -> tuple[float, ...]:
        if dt == self._cache_dt:
            return self._cache
        a, c = self.a, self.c
        s = 0.5 * c                      # A + sI = M with M² = (s² − a) I
        delta = s * s - a
        e = math.exp(-s * dt)
        if delta < 0.0:
            w = math.sqrt(-delta)
            co, si = math.cos(w * dt), math.sin(w * dt) / w
        elif delta > 0.0:
            w = math.sqrt(delta)
            co, si = math.cosh(w * dt), math.sinh(w * dt) / w
        else:
            co, si = 1.0, dt
        # Φ = e^{-s dt} (co·I + si·M),  M = [[s, 1], [-a, s - c]]
        p11 = e * (co + si * s)
        p12 = e * si
        p21 = e * (-si * a)
        p22 = e * (co + si * (s - c))
        # Γ = A⁻¹ (Φ − I) B,  A⁻¹ = [[-c/a, -1/a], [1, 0]],  B = (0, bg)
        g1 = (-c / a * p12 - (p22 - 1.0) / a) * self.bg
        g2 = p12 * self.bg
        self._cache_dt, self._cache = dt, (p11, p12, p21, p22, g1, g2)
        return self._cache

    def transition(self, dt: float) -> tuple[tuple[float, float, float, float], tuple[float, float]]:
        """The exact ZOH discretisation over ``dt``: Φ (row-major p11, p12, p21, p22) and Γ."""
        p11, p12, p21, p22, g1, g2 = self._transition(dt)
        return (p11, p12, p21, p22), (g1, g2)

    def step(self, theta: float, omega: float, voltage: float, dt: float) -> tuple[float, float]:
        if dt <= 0.0:
            return theta, omega
        p11, p12, p21, p22, g1, g2 = self._transition(dt)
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


def make_plant(params: PendulumParams, nonlinear: bool = False) -> LinearPlant | NonlinearPlant:
    return NonlinearPlant(params) if nonlinear else LinearPlant(params)
