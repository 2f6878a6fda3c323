"""The simulated plant against an independent scipy solution of eq. 8."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rig.plant import PendulumParams
from rig.sim_device.plant import LinearPlant, NonlinearPlant

P = PendulumParams()


def reference(nonlinear: bool, x0, voltages, dt):
    """solve_ivp of eq. 8 (or its sin θ form) with a piecewise-constant voltage."""
    A, B = np.array(P.matrices()[0]), np.array(P.matrices()[1])
    x = np.array(x0, dtype=float)
    out = []
    for v in voltages:
        def f(t, y, v=v):
            if nonlinear:
                return [y[1], -P.stiffness * math.sin(y[0]) - P.damping * y[1] + P.gain * v]
            return A @ y + B * v
        x = solve_ivp(f, (0, dt), x, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
        out.append(x.copy())
    return np.array(out)


@pytest.mark.parametrize("nonlinear, tol", [(False, 1e-10), (True, 1e-9)])
@pytest.mark.parametrize("dt", [1e-3, 3.7e-4, 0.02])
def test_plant_matches_scipy(nonlinear: bool, tol: float, dt: float) -> None:
    rng = np.random.default_rng(1)
    volts = rng.uniform(-5, 5, 200)
    plant = NonlinearPlant(P) if nonlinear else LinearPlant(P)
    x = (0.3, -0.5)
    got = []
    for v in volts:
        x = plant.step(*x, v, dt)
        got.append(x)
    ref = reference(nonlinear, (0.3, -0.5), volts, dt)
    assert np.max(np.abs(np.array(got) - ref)) < tol


def test_table1_natural_frequency() -> None:
    # the paper: natural frequency of the uncontrolled system about 1.1 Hz
    assert math.sqrt(P.stiffness) / (2 * math.pi) == pytest.approx(1.1, abs=0.01)


def test_nonlinear_differs_at_large_angle() -> None:
    lin, non = LinearPlant(P), NonlinearPlant(P)
    a, b = (1.0, 0.0), (1.0, 0.0)
    for _ in range(300):
        a, b = lin.step(*a, 0.0, 1e-3), non.step(*b, 0.0, 1e-3)
    assert abs(a[0] - b[0]) > 0.01
