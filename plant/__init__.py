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
from typing import Annotated

from pydantic import Field

__all__ = ["PendulumParams", "PlantOverride"]

# each parameter's unit, for figures and reports (the sweep plots' axes)
UNITS = {"m": "kg", "l": "m", "g": "m/s^2", "J": "kg m^2", "Ra": "Ohm", "Kb": "V s/rad", "Ki": "N m/A",
         "b": "N m s/rad", "coulomb": "N m"}

# Physical ranges of a bench motor-pendulum (SI units): wide enough for any lab rig of this kind,
# narrow enough that the model's arithmetic stays finite and a typo (a missing exponent, a value in
# the wrong unit) is caught.
Mass = Annotated[float, Field(gt=1e-4, le=100.0)]          # kg
Length = Annotated[float, Field(gt=1e-3, le=10.0)]         # m
Gravity = Annotated[float, Field(gt=0.1, le=100.0)]        # m/s^2 (Earth 9.81; any planet-like value)
Inertia = Annotated[float, Field(gt=1e-8, le=10.0)]        # kg m^2
Resistance = Annotated[float, Field(gt=1e-3, le=1e4)]      # Ohm
MotorConstant = Annotated[float, Field(gt=1e-5, le=10.0)]  # V s/rad (Kb) or N m/A (Ki)
Friction = Annotated[float, Field(ge=0.0, le=10.0)]        # N m s/rad (0: frictionless; back-emf still damps)


@dataclass(frozen=True)
class PendulumParams:
    """Table 1 of the paper."""

    m: Mass = 0.125
    l: Length = 0.33
    g: Gravity = 9.807
    J: Inertia = 0.0042
    Ra: Resistance = 3.4
    Kb: MotorConstant = 0.0592
    Ki: MotorConstant = 0.0592
    b: Friction = 0.0045
    # N m: the model's Coulomb friction torque. Only an identified plant sets it (rig.yaml
    # ``plant: {from: plant.yaml}``, rig.config_io.plant_source); the friction feed-forward reads
    # it. The simulator's friction is sim.yaml's own (PlantOverride.coulomb), like any physics
    # the model may get wrong.
    coulomb: Annotated[float, Field(ge=0.0, le=10.0)] = 0.0

    @property
    def friction(self) -> float:
        """c = coulomb/J: the friction's angular deceleration (rad/s²), the identified c."""
        return self.coulomb / self.J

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

    m: Mass | None = None
    l: Length | None = None
    g: Gravity | None = None
    J: Inertia | None = None
    Ra: Resistance | None = None
    Kb: MotorConstant | None = None
    Ki: MotorConstant | None = None
    b: Friction | None = None
    # N m: Coulomb friction torque of the bearing and motor (the simulator's own: the model has none)
    coulomb: Annotated[float, Field(ge=0.0, le=10.0)] = 0.0

    def changes(self) -> dict[str, float]:
        """The PendulumParams fields this section sets (coulomb is the simulator's own)."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None and k != "coulomb"}

    def apply(self, params: PendulumParams) -> PendulumParams:
        changes = self.changes()
        return dataclasses.replace(params, **changes) if changes else params
