"""The motor-pendulum's parameters (paper eq. 8, Table 1): what both sides of the wire know of the
plant.  The rig's control side (model, sensing, tuning, margins) and the simulated device
(sim_device, which integrates the physics) both import this package; it imports nothing of
either, nor of rig.drivers (tests/test_import_direction.py checks it).

* ``PendulumParams``: rig.yaml's ``plant:`` section, the model's and by default the simulator's;
* ``PlantOverride``: sim.yaml's ``plant:`` section, simulated physics that differ from the model.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

__all__ = ["PARAM_RANGES", "UNITS", "PendulumParams", "PlantOverride"]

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


def zoh_transition(a: float, c: float, bg: float, dt: float) -> tuple[float, float, float, float, float, float]:
    """(p11, p12, p21, p22, g1, g2): Φ and Γ of x' = [[0, 1], [−a, −c]] x + [0, bg] V over ``dt``
    under a held V, in closed form with plain floats and libm. The simulated plant steps with it
    and the Kalman design discretises with it: the same bits on every machine, which a LAPACK
    matrix exponential does not give (its kernels differ between CPUs)."""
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
    g1 = (-c / a * p12 - (p22 - 1.0) / a) * bg
    g2 = p12 * bg
    return p11, p12, p21, p22, g1, g2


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
