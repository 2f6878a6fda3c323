"""The simulator's Coulomb friction (rig.sim_device.friction) against an independent integrator:
scipy's solve_ivp (DOP853 at rtol 1e-11) on θ̈ = −a θ − c θ̇ + B V − f·sign(θ̇), run phase by phase
with terminal events at θ̇ = 0 and the stick condition |B V − a θ| ≤ f decided here, in the test.
Also: coulomb 0 keeps the exact linear plant (the lockstep fast path and golden sessions depend on
it), and the config refuses friction with the nonlinear plant in one line."""
from __future__ import annotations

import math
import random

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rig.plant import PendulumParams, PlantOverride
from rig.sim_device.device import SimConfig
from rig.sim_device.friction import FrictionPlant
from rig.sim_device.plant import LinearPlant, make_plant

TOL = 1e-8      # rad and rad/s: the stated agreement of the two integrators over a piece


def _reference(a: float, c: float, bg: float, f: float, theta: float, omega: float, v: float,
               dt: float) -> tuple[float, float]:
    """(θ, θ̇) after dt under held v, by solve_ivp between the zeros of θ̇."""
    t = 0.0
    while t < dt:
        if omega == 0.0:
            force = bg * v - a * theta
            if abs(force) <= f:
                return theta, 0.0
            sign = math.copysign(1.0, force)
        else:
            sign = math.copysign(1.0, omega)

        def rhs(_t: float, x: np.ndarray) -> list[float]:
            return [x[1], -a * x[0] - c * x[1] + bg * v - f * sign]

        def stop(_t: float, x: np.ndarray) -> float:
            return x[1]
        stop.terminal, stop.direction = True, -sign          # type: ignore[attr-defined]
        # a phase from rest starts at θ̇ = 0 and leaves it the ``sign`` way: only a zero reached
        # from that side (direction −sign) ends it
        sol = solve_ivp(rhs, (t, dt), [theta, omega], method="DOP853", rtol=1e-11, atol=1e-13, events=stop)
        if sol.status == 1:
            t = float(sol.t_events[0][0])
            theta, omega = float(sol.y_events[0][0][0]), 0.0
        else:
            theta, omega, t = float(sol.y[0, -1]), float(sol.y[1, -1]), dt
    return theta, omega


def _random_plant(rng: random.Random) -> tuple[PendulumParams, float]:
    base = PendulumParams()
    params = PendulumParams(**{k: getattr(base, k) * rng.uniform(0.7, 1.3)
                               for k in ("m", "l", "J", "Ra", "Kb", "Ki", "b")})
    return params, rng.uniform(0.0, 2.0) * params.J       # friction up to 2 rad/s²


@pytest.mark.parametrize("seed", range(4))
def test_friction_plant_matches_solve_ivp_through_reversals_and_sticking(seed: int) -> None:
    rng = random.Random(seed)
    params, coulomb = _random_plant(rng)
    plant = FrictionPlant.from_params(params, coulomb)
    a, c, bg, f = params.stiffness, params.damping, params.gain, coulomb / params.J
    theta, omega = rng.uniform(-0.2, 0.2), rng.uniform(-1.0, 1.0)
    stops = sticks = 0
    for _ in range(300):
        v = rng.choice((0.0, rng.uniform(-2.0, 2.0)))
        dt = rng.choice((1e-3, rng.uniform(1e-4, 0.05), rng.uniform(0.1, 1.0)))
        got = plant.step(theta, omega, v, dt)
        want = _reference(a, c, bg, f, theta, omega, v, dt)
        assert got[0] == pytest.approx(want[0], abs=TOL) and got[1] == pytest.approx(want[1], abs=TOL)
        stops += omega != 0.0 and (got[1] == 0.0 or got[1] * omega < 0.0)
        sticks += got[1] == 0.0
        theta, omega = got
    assert stops > 3 and sticks > 0          # the pieces went through reversals and stuck spells


def test_long_steps_reverse_many_times_exactly() -> None:
    """One long step (a real-clock gap) crosses several zeros of θ̇: the chunking finds each."""
    params = PendulumParams()
    plant = FrictionPlant.from_params(params, 0.3 * params.J)
    a, c, bg, f = params.stiffness, params.damping, params.gain, 0.3
    got = plant.step(0.3, 0.0, 0.0, 3.0)
    want = _reference(a, c, bg, f, 0.3, 0.0, 0.0, 3.0)
    assert got == pytest.approx(want, abs=TOL)
    # the free decay of a Coulomb-damped pendulum loses 2f/a of amplitude a half-swing: it
    # ends stuck inside the dead band, not at 0
    end = plant.step(0.3, 0.0, 0.0, 60.0)
    assert end[1] == 0.0 and 0.0 < abs(end[0]) <= f / a


def test_stuck_pendulum_stays_put_under_small_forcing() -> None:
    params = PendulumParams()
    f = 1.0
    plant = FrictionPlant.from_params(params, f * params.J)
    theta = 0.5 * f / params.stiffness
    assert plant.step(theta, 0.0, 0.0, 1.0) == (theta, 0.0)
    v_break = (f + params.stiffness * theta) / params.gain        # B V − a θ = f: still held
    assert plant.step(theta, 0.0, v_break * 0.999, 0.1) == (theta, 0.0)
    moved = plant.step(theta, 0.0, v_break * 1.01, 0.1)
    assert moved[0] > theta


def test_no_friction_is_the_exact_linear_plant() -> None:
    """coulomb 0 (the default) builds today's LinearPlant, so sessions rerun bit for bit."""
    assert PlantOverride().coulomb == 0.0
    assert type(make_plant(PendulumParams(), False, PlantOverride().coulomb)) is LinearPlant
    # and the friction plant with f → 0 agrees with it
    params = PendulumParams()
    lin, fr = LinearPlant(params), FrictionPlant.from_params(params, 0.0)
    x_lin = x_fr = (0.05, 0.3)
    for k in range(2000):
        v = math.sin(k * 0.01)
        x_lin, x_fr = lin.step(*x_lin, v, 1e-3), fr.step(*x_fr, v, 1e-3)
    assert x_fr == pytest.approx(x_lin, abs=1e-12)


def test_coulomb_is_checked_in_one_line() -> None:
    """A friction torque out of range, or friction with the nonlinear plant, is one line naming
    sim.yaml and the field, as any bad value of the file is."""
    from rig.config.load import load_config
    from rig.config_io.strict_yaml import ConfigError
    for overrides, field in (({"sim.plant.coulomb": -1.0}, "plant.coulomb"),
                             ({"sim.plant.coulomb": 11.0}, "plant.coulomb"),
                             ({"sim.nonlinear": True, "sim.plant.coulomb": 0.01}, "plant.coulomb")):
        with pytest.raises(ConfigError) as info:
            load_config(overrides=overrides)
        line = str(info.value)
        assert "\n" not in line and "sim.yaml" in line and field in line, line
    assert load_config(overrides={"sim.plant.coulomb": 0.01}).sim.plant.coulomb == 0.01


@pytest.mark.parametrize("hardware", ["rig_nodes", "cia402"])
def test_sim_plant_coulomb_reaches_both_simulated_profiles(hardware: str) -> None:
    """``sim.plant.coulomb`` changes the simulated physics of either profile's device; an explicit 0 is
    today's run, bit for bit."""
    from rig.config.load import load_config
    from rig.runner import run

    lockstep = {"loop.clock": "sim", "loop.duration": 1.2, "loop.settle_time": 1.0, "sensing.scheme": "foh",
                "hardware": hardware}
    base, zero, rough = (run(load_config(overrides=lockstep | extra)).records
                         for extra in ({}, {"sim.plant.coulomb": 0.0}, {"sim.plant.coulomb": 0.005}))
    assert np.array_equal(base["theta_true"], zero["theta_true"])
    assert not np.array_equal(base["theta_true"], rough["theta_true"])
    # the rig's model has no friction: its feed-forward is the same
    assert np.array_equal(base["v_d"], rough["v_d"])
