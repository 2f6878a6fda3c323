"""Identification (rig.analysis.identify) on data from the simulator: the sim_device plant with
Coulomb friction (rig.sim_device.plant.make_plant, the device's own integration), sampled at
1 kHz and quantised at 4000 counts/rev with the device's floor quantiser. Plants are drawn at
random (fixed seeds) with every Table 1 parameter within ±30 % and the friction c between 0 and
0.2·b0·max|V_d|, V_d being eq. 9's feed-forward of the rig's model (Table 1) on the configured
trajectory. Issue 25's tolerances: a1 and b0 within 1 %, a2 within 3 %, c within max(10 %,
0.02 rad/s²), and ≥ 90 % of the true values within 3 bootstrap standard errors."""
from __future__ import annotations

import functools
import math
import random

import numpy as np
import pytest

from rig.analysis.identify import (PARAMETERS, Model, adapt_amplitude, derive_physical, excitation, fit_percent,
                                   identify, quantisation_step, simulate)
from rig.config.load import load_config
from rig.plant import PendulumParams
from rig.sim_device.plant import make_plant

DT = 1e-3
COUNTS_PER_REV = 4000
RAD_PER_COUNT = 2.0 * math.pi / COUNTS_PER_REV
DURATION = 14.0                 # s of excitation (issue 25: ≤ 20 s)
SEEDS = range(6)
N_BOOT = 12


def _max_feedforward(model: PendulumParams) -> float:
    """max |V_d| of eq. 9 on the configured sinusoid θ_d = A sin(2π f t), from its phasor."""
    traj = load_config().control.trajectory
    w = 2.0 * math.pi * traj.frequency
    return traj.amplitude * abs(complex(model.stiffness - w * w, model.damping * w)) / model.gain


def _draw(seed: int) -> tuple[PendulumParams, float]:
    """A plant within ±30 % of Table 1 and its friction c (rad/s²)."""
    rng = random.Random(seed)
    base = PendulumParams()
    params = PendulumParams(**{k: getattr(base, k) * rng.uniform(0.7, 1.3)
                               for k in ("m", "l", "J", "Ra", "Kb", "Ki", "b")})
    c_max = 0.2 * base.gain * _max_feedforward(base)
    c = 0.0 if seed == 0 else rng.uniform(0.0, c_max)       # one frictionless plant, the rest rough
    return params, c


def _measure(params: PendulumParams, c: float, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(encoder angle, true angle) at each sample of the simulated device under ``u``."""
    plant = make_plant(params, False, c * params.J)
    theta = omega = 0.0
    y, truth = np.empty(len(u)), np.empty(len(u))
    for k, v in enumerate(u.tolist()):
        truth[k] = theta
        y[k] = math.floor(theta / RAD_PER_COUNT) * RAD_PER_COUNT
        theta, omega = plant.step(theta, omega, v, DT)
    return y, truth


@functools.lru_cache(maxsize=None)
def _identified(seed: int):
    params, c = _draw(seed)
    limit = load_config().control.safety.angle_limit
    shape = excitation("chirp", DURATION, DT, 1.0, seed=seed)

    def peak_counts(amplitude: float) -> float:
        y, _ = _measure(params, c, amplitude * shape)
        return float(np.max(np.abs(y))) / RAD_PER_COUNT

    window = 0.6 * limit / RAD_PER_COUNT          # rig identify's window: 0.6 of the angle limit ...
    amplitude, _ = adapt_amplitude(peak_counts, 0.2, 10.0, max(50.0, 0.5 * window), window)  # ... its upper half
    u = amplitude * shape
    y, truth = _measure(params, c, u)
    return params, c, u, y, truth, identify(y, u, DT, n_boot=N_BOOT, seed=seed)


def _truth(params: PendulumParams, c: float) -> dict[str, float]:
    return {"a1": params.stiffness, "a2": params.damping, "b0": params.gain, "coulomb": c}


@pytest.mark.parametrize("seed", SEEDS)
def test_recovers_a_random_plant_within_the_tolerances(seed: int) -> None:
    params, c, u, y, truth, ident = _identified(seed)
    got, want = ident.fit.model.as_dict(), _truth(params, c)
    assert got["a1"] == pytest.approx(want["a1"], rel=0.01)
    assert got["b0"] == pytest.approx(want["b0"], rel=0.01)
    assert got["a2"] == pytest.approx(want["a2"], rel=0.03)
    assert abs(got["coulomb"] - c) <= max(0.1 * c, 0.02)
    # the excitation stayed inside the motion window it was adapted to
    assert 50 * RAD_PER_COUNT <= np.max(np.abs(y)) <= 0.6 * load_config().control.safety.angle_limit
    # the validation tail is predicted as well as the true plant predicts it (the quantisation's limit)
    n = ident.n_estimation
    true_sim = simulate(Model(**want), 0.0, 0.0, u, DT)
    true_fit = fit_percent(y[n:], true_sim[n:] + np.mean(y[:n] - true_sim[:n]))
    assert ident.fit_percent >= true_fit - 0.5


def test_bootstrap_standard_errors_cover_the_true_values() -> None:
    """Issue 25: over the plants, ≥ 90 % of the true values lie within 3 bootstrap standard errors
    (c = 0 of the frictionless plant sits on its bound and is left out). The records are
    quantisation-limited, so the bootstrap re-draws the count (the encoder's zero at a random
    fraction of a count); the residual-block bootstrap it replaced put 20 of these 23 inside."""
    inside, total = 0, 0
    for seed in SEEDS:
        params, c, _, _, _, ident = _identified(seed)
        assert ident.bootstrap == "quantisation" and ident.step == pytest.approx(RAD_PER_COUNT, rel=1e-9)
        got = ident.fit.model.as_dict()
        for k, v in _truth(params, c).items():
            if v:
                total += 1
                inside += abs(got[k] - v) <= 3.0 * ident.stderr[k]
    assert total == 4 * len(SEEDS) - 1
    assert inside >= 0.9 * total, f"{inside} of {total} within 3 standard errors"


def test_a_record_with_noise_beyond_the_count_gets_the_block_bootstrap() -> None:
    """Noise other than the quantisation is not re-drawn by the count bootstrap: a quantised record
    plus two counts of white noise falls back to resampling residual blocks; a record that is not
    on a grid has no step."""
    params, c = _draw(2)
    u = excitation("chirp", 4.0, DT, 0.8, seed=2)
    y, _ = _measure(params, c, u)
    rng = np.random.default_rng(7)
    assert quantisation_step(y) == pytest.approx(RAD_PER_COUNT, rel=1e-9)
    noisy = y + rng.normal(0.0, 2.0 * RAD_PER_COUNT, len(y))
    assert quantisation_step(noisy) is None
    noisy_counts = np.round(noisy / RAD_PER_COUNT) * RAD_PER_COUNT       # noisy, yet on the grid
    ident = identify(noisy_counts, u, DT, n_boot=2, seed=0)
    assert ident.step == pytest.approx(RAD_PER_COUNT, rel=1e-9) and ident.bootstrap == "block"


def test_the_fit_model_is_the_simulators_plant() -> None:
    """simulate() of the true combinations reproduces the simulator's true angle bit for bit."""
    params, c, u, _, truth, _ = _identified(1)
    got = simulate(Model(params.stiffness, params.damping, params.gain, c), 0.0, 0.0, u, DT)
    assert np.array_equal(got, truth)


def test_fit_percent_is_matlab_compare_nrmse() -> None:
    y = np.array([0.0, 1.0, 2.0, 3.0])
    assert fit_percent(y, y) == 100.0
    assert fit_percent(y, np.full(4, y.mean())) == 0.0
    assert fit_percent(y, y + np.array([1.0, -1.0, 1.0, -1.0])) == pytest.approx(100 * (1 - 2 / math.sqrt(5)))


def test_derived_physical_set_inverts_the_combinations() -> None:
    p, tau = PendulumParams(), 0.003
    model = Model(p.stiffness, p.damping, p.gain, tau / p.J)
    for given in ({"Ra": p.Ra, "Ki": p.Ki}, {"J": p.J, "Ki": p.Ki}, {"J": p.J, "Ra": p.Ra}):
        d = derive_physical(model, "voltage", p.g, given)
        for k, v in {"J": p.J, "b": p.b, "ml": p.m * p.l, "Ki": p.Ki, "Kb": p.Ki, "Ra": p.Ra,
                     "friction_torque": tau}.items():
            assert d[k] == pytest.approx(v, rel=1e-12), (given, k)
    torque = derive_physical(Model(p.stiffness, p.b / p.J, 1.0 / p.J, tau / p.J), "torque", p.g, {})
    assert torque["J"] == pytest.approx(p.J) and torque["b"] == pytest.approx(p.b)
    with pytest.raises(ValueError, match=r"^--given: voltage mode needs exactly two of Ra, Ki, J \(got 1\)$"):
        derive_physical(model, "voltage", p.g, {"Ra": 3.4})
    with pytest.raises(ValueError, match=r"^--given Kb: not one of Ra, Ki, J$"):
        derive_physical(model, "voltage", p.g, {"Ra": 3.4, "Kb": 0.05})


@pytest.mark.parametrize("kind", ["chirp", "prbs", "steps"])
def test_excitations_keep_their_amplitude_and_band(kind: str) -> None:
    u = excitation(kind, 10.0, DT, 2.5, band=(0.2, 3.0), seed=3)
    assert len(u) == 10_000 and np.max(np.abs(u)) <= 2.5 and np.max(np.abs(u)) > 2.0
    if kind != "steps":
        spectrum = np.abs(np.fft.rfft(u)) ** 2
        freqs = np.fft.rfftfreq(len(u), DT)
        assert spectrum[freqs <= 6.0].sum() > 0.8 * spectrum.sum()   # the energy sits in and near the band


def test_adapt_amplitude_raises_until_the_motion_is_enough_and_refuses_when_it_cannot() -> None:
    # a plant with a dead band: no motion below 0.5 V, then 100 counts per volt
    def counts(a: float) -> float:
        return max(0.0, a - 0.5) * 100.0
    amplitude, trials = adapt_amplitude(counts, 0.1, 10.0, 50.0, 150.0)
    assert 50.0 <= counts(amplitude) <= 150.0 and trials[0] == (0.1, 0.0)
    with pytest.raises(ValueError, match=r"^excitation: no amplitude up to 0\.8 V moved the pendulum"):
        adapt_amplitude(counts, 0.1, 0.8, 50.0, 150.0)


def test_rig_identify_on_the_embedded_device_and_from_its_session(tmp_path, capsys, monkeypatch) -> None:
    """The command end to end in lockstep: a simulated plant unlike the model (sim.plant.*, with
    friction), its numbers recovered; --from the logged session gives the same numbers; --out onto
    an existing path is refused in one line."""
    from rig.cli import main
    import yaml

    monkeypatch.chdir(tmp_path)
    params, c = _draw(4)
    sets = [f"sim.plant.{k}={getattr(params, k)!r}" for k in ("m", "l", "J", "Ra", "Kb", "Ki", "b")]
    sets.append(f"sim.plant.coulomb={c * params.J!r}")
    argv = ["identify", "--clock", "sim", "--duration", "10", "--boot", "3", "--quiet", "--out", "id1",
            "--given", "Ra=3.4", "--given", "Ki=0.0592"] + [a for s in sets for a in ("--set", s)]
    assert main(argv) == 0
    doc = yaml.safe_load((tmp_path / "id1" / "plant.yaml").read_text())
    got = doc["identified"]
    assert got["a1"] == pytest.approx(params.stiffness, rel=0.01)
    assert got["b0"] == pytest.approx(params.gain, rel=0.01)
    assert got["a2"] == pytest.approx(params.damping, rel=0.03)
    assert abs(got["coulomb"] - c) <= max(0.1 * c, 0.02)
    assert doc["mode"] == "voltage" and "derived" in doc and set(doc["stderr"]) == set(PARAMETERS)
    assert {"identify.md", "identify_validation.png", "identify_residuals.png"} <= {
        p.name for p in (tmp_path / "id1").iterdir()}
    session = doc["excitation"]["session"]
    capsys.readouterr()
    assert main(["identify", "--from", session, "--boot", "3", "--quiet", "--out", "id2",
                 "--given", "Ra=3.4", "--given", "Ki=0.0592"]) == 0
    again = yaml.safe_load((tmp_path / "id2" / "plant.yaml").read_text())
    assert again["identified"] == got and again["stderr"] == doc["stderr"]
    assert again["fit_percent"] == doc["fit_percent"]
    capsys.readouterr()
    assert main(["identify", "--from", session, "--out", "id1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["rig: error: id1: holds an earlier output (plant.yaml, identify.md, identify_validation.png, "
                   "identify_residuals.png); --out replaces it only with --force"]


@pytest.mark.parametrize("argv, line", [
    (["--given", "Ra"], "rig: error: --given Ra: expected NAME=NUMBER, e.g. Ra=3.4"),
    (["--given", "Ra=3.4"], "rig: error: --given: voltage mode needs exactly two of Ra, Ki, J (got 1)"),
    ([], "rig: error: {path}: not a rig session file"),
])
def test_rig_identify_bad_input_is_one_line(tmp_path, capsys, argv, line) -> None:
    from rig.cli import main
    empty = tmp_path / "none.mcap"
    empty.write_bytes(b"")
    code = main(["identify", "--from", str(empty), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith(line.format(path=empty))
