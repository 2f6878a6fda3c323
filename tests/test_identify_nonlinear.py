"""``rig identify --nonlinear``: the gravity term −a1 sin θ, integrated by RK4 (no closed-form
step), against the truth of the simulator's ``sim.nonlinear: true`` plant and of scipy's DOP853.

On a large-amplitude excitation (0.39 rad swings in a 0.45 rad window, sin θ/θ down to 0.975) the linear fit's a1
is biased past issue 25's 1 % and the nonlinear fit recovers it within the tolerances."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rig.analysis.identify import Model, excitation, simulate_nonlinear
from rig.plant import PendulumParams

DT = 1e-3


def test_the_nonlinear_simulation_is_within_1e_10_rad_of_dop853() -> None:
    """Frictionless, a 4 s chirp of 2 V on Table 1 (swings to 0.39 rad): each held sample
    integrated by DOP853 at rtol 1e-12, written here from the equation, not the rig's code."""
    p = PendulumParams()
    a1, a2, b0 = p.stiffness * 1.1, p.damping * 0.8, p.gain * 1.2      # not Table 1 exactly
    u = excitation("chirp", 4.0, DT, 2.0)
    got = simulate_nonlinear(Model(a1, a2, b0, 0.0), 0.01, -0.2, u, DT)
    x = np.array([0.01, -0.2])
    want = np.empty(len(u))
    for k, v in enumerate(u.tolist()):
        want[k] = x[0]
        sol = solve_ivp(lambda t, s, v=v: [s[1], -a1 * math.sin(s[0]) - a2 * s[1] + b0 * v], (0.0, DT), x,
                        method="DOP853", rtol=1e-12, atol=1e-14)
        x = sol.y[:, -1]
    assert np.max(np.abs(want)) > 0.3                      # large enough for sin θ to matter
    assert np.max(np.abs(got - want)) < 1e-10


def test_a_stuck_pendulum_stays_stuck_under_friction() -> None:
    """At rest with |b0 u − a1 sin θ| ≤ c the friction holds it; past c it moves, the right way."""
    m = Model(40.0, 1.0, 4.0, 2.0)
    held = simulate_nonlinear(m, 0.0, 0.0, np.full(50, 0.4), DT)        # b0 u = 1.6 < c
    assert np.all(held == 0.0)
    moved = simulate_nonlinear(m, 0.0, 0.0, np.full(50, 0.6), DT)       # 2.4 > c
    assert moved[-1] > 0.0


def test_rig_identify_nonlinear_recovers_a1_where_the_linear_fit_is_biased(tmp_path, capsys, monkeypatch) -> None:
    """Lockstep on the simulator's nonlinear plant (Table 1, frictionless: the simulator has no
    nonlinear friction), excited to 0.9 × safety.angle_limit: ``--nonlinear`` recovers a1, a2, b0
    within issue 25's tolerances; ``--from`` the same session fitted linearly misses a1 by more
    than 1 %."""
    from rig.cli import main
    import yaml

    monkeypatch.chdir(tmp_path)
    p = PendulumParams()
    argv = ["identify", "--clock", "sim", "--duration", "8", "--boot", "2", "--quiet",
            "--set", "sim.nonlinear=true", "--set", "identify.angle_margin=0.9", "--set", "identify.min_counts=220"]
    assert main([*argv, "--nonlinear", "--out", "nl"]) == 0
    doc = yaml.safe_load((tmp_path / "nl" / "plant.yaml").read_text())
    got = doc["identified"]
    assert doc["excitation"]["gravity"].startswith("−a1 sin θ")
    assert got["a1"] == pytest.approx(p.stiffness, rel=0.01)
    assert got["b0"] == pytest.approx(p.gain, rel=0.01)
    assert got["a2"] == pytest.approx(p.damping, rel=0.03)
    assert abs(got["coulomb"]) <= 0.02
    capsys.readouterr()
    assert main(["identify", "--from", doc["excitation"]["session"], "--boot", "2", "--quiet", "--out", "lin"]) == 0
    lin = yaml.safe_load((tmp_path / "lin" / "plant.yaml").read_text())
    assert lin["excitation"]["gravity"].startswith("−a1 θ")
    assert abs(lin["identified"]["a1"] / p.stiffness - 1.0) > 0.01       # the bias --nonlinear removes
    assert lin["fit_percent"] < doc["fit_percent"]
