"""The rig's model-based parts: eq. 7 reference, eq. 9 feed-forward and the gain design.

The controller uses the same Table 1 parameters as the simulator (PendulumParams), but
only through eq. 8's linear A and B̄: the rig never sees the simulator's state.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

import numpy as np
from pydantic import Field

from rig.plant import PendulumParams


@dataclass(frozen=True)
class Trajectory:
    """θ_d = amplitude · sin(2π·frequency·t) (eq. 7: 0.1 rad at 2 Hz)."""

    amplitude: Annotated[float, Field(gt=0, le=math.pi)] = 0.1     # rad
    frequency: Annotated[float, Field(gt=0)] = 2.0                  # Hz

    def at(self, t: float) -> tuple[float, float, float]:
        """θ_d, θ̇_d, θ̈_d at time t."""
        w = 2.0 * math.pi * self.frequency
        s, c = math.sin(w * t), math.cos(w * t)
        a = self.amplitude
        return a * s, a * w * c, -a * w * w * s

    @property
    def peak_to_peak(self) -> float:
        return 2.0 * self.amplitude


def feedforward(params: PendulumParams, th: float, thd: float, thdd: float, friction: bool = False) -> float:
    """V_d of eq. 9: the armature voltage that makes the linear model follow θ_d exactly; with
    ``friction``, plus c·sign(θ̇_d)/b0, the voltage that cancels the model's Coulomb friction."""
    v_d = (thdd + params.damping * thd + params.stiffness * th) / params.gain
    if friction and params.coulomb > 0.0 and thd != 0.0:
        v_d = v_d + math.copysign(params.friction / params.gain, thd)
    return v_d


def discretise(params: PendulumParams, period: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH discretisation (Φ, Γ) of eq. 8 at the loop period."""
    A, B = (np.array(m, dtype=float) for m in params.matrices())
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = A, B
    import scipy.linalg          # here, not at import: config checks must not pay for scipy
    E = scipy.linalg.expm(M * period)
    return E[:2, :2], E[:2, 2:3]


def lqr_gains(params: PendulumParams, period: float, q_angle: float, q_velocity: float,
              r: float) -> tuple[float, float]:
    """Discrete LQR on the ZOH model, so the gain accounts for the 1 kHz hold.

    Returns K for u = −K·e with e = (θ_d − θ, θ̇_d − θ̇); since u = V_d − V_a, the command
    is V_a = V_d + K·e.
    """
    Phi, Gam = discretise(params, period)
    Q = np.diag([q_angle, q_velocity])
    R = np.array([[r]])
    import scipy.linalg
    P = scipy.linalg.solve_discrete_are(Phi, Gam, Q, R)
    K = np.linalg.solve(R + Gam.T @ P @ Gam, Gam.T @ P @ Phi)
    # The error dynamics are e' = A e + B u with u = -K e → (Φ - Γ K) stable.
    return float(K[0, 0]), float(K[0, 1])


def closed_loop_poles(params: PendulumParams, period: float, k: tuple[float, float]) -> np.ndarray:
    """Continuous-equivalent poles (1/s) of the sampled error dynamics under u = −K e."""
    Phi, Gam = discretise(params, period)
    z = np.linalg.eigvals(Phi - Gam @ np.array([k]))
    return np.log(z.astype(complex)) / period
