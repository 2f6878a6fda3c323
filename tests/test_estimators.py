"""The two estimators beyond the paper: count-transition timing (edge) and the Kalman filter."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rig.sensing.encoder import EncoderModel
from rig.sensing.schemes.edge import EdgeTimingSensing
from rig.sensing.schemes.kalman import KalmanConfig, KalmanSensing
from rig.control.model import discretise, feedforward
from rig.plant import PendulumParams

T = 1e-3
COUNT = 2 * math.pi / 4000
P = PendulumParams()


def _floor(theta: float) -> float:
    return math.floor(theta / COUNT) * COUNT


# ---------------------------------------------------------------- edge


@pytest.mark.parametrize("speed_counts_per_s", [150.0, 700.0, 2500.0])
def test_edge_beats_the_count_on_a_ramp(speed_counts_per_s: float) -> None:
    # the ZOH of a ramp is off by up to a count plus the half-period lag; the crossing fit
    # gets within a third of a count, at any speed
    v = speed_counts_per_s * COUNT
    e = EdgeTimingSensing(T, EncoderModel(COUNT), lead=0.5, window=20.0)
    e.reset(0.0)
    errs, zoh = [], []
    for k in range(1, 600):
        x = _floor(v * k * T + 0.3 * COUNT)
        truth = v * (k + 0.5) * T + 0.3 * COUNT
        errs.append(e.update(x) - truth)
        zoh.append(x - truth)
    worst = max(abs(x) for x in errs[-300:])
    assert worst < COUNT / 3
    assert worst < 0.5 * max(abs(x) for x in zoh[-300:])


def test_edge_multi_count_jump_in_one_period() -> None:
    e = EdgeTimingSensing(T, EncoderModel(COUNT), lead=0.0, window=20.0)
    e.reset(0.0)
    v = 3.5 * COUNT / T          # 3.5 counts per sample: each boundary crossed gets its own time
    out = [e.update(_floor(v * k * T)) - v * k * T for k in range(1, 200)]
    assert max(abs(x) for x in out[-100:]) < 0.3 * COUNT


def test_edge_at_the_sample_instant_stays_in_the_count_cell() -> None:
    e = EdgeTimingSensing(T, EncoderModel(COUNT), lead=0.0)
    e.reset(0.0)
    w = 2 * math.pi * 2.0
    for k in range(1, 2000):
        x = _floor(0.1 * math.sin(w * k * T))
        est = e.update(x)
        assert x - 1e-12 <= est <= x + COUNT + 1e-12


@pytest.mark.parametrize("quantiser", ["floor", "round"])
def test_edge_knows_the_quantiser_convention(quantiser: str) -> None:
    # same motion, two count conventions: both estimates are unbiased; the wrong convention is not
    v = 0.37 * COUNT / T
    q = (lambda th: math.floor(th / COUNT) * COUNT) if quantiser == "floor" else \
        (lambda th: round(th / COUNT) * COUNT)
    bias = {}
    for assumed in ("floor", "round"):
        e = EdgeTimingSensing(T, EncoderModel(COUNT, assumed), lead=0.0, window=20.0)
        e.reset(0.0)
        errs = [e.update(q(v * k * T)) - v * k * T for k in range(1, 800)]
        bias[assumed] = abs(float(np.mean(errs[200:])))
    other = "round" if quantiser == "floor" else "floor"
    assert bias[quantiser] < 0.05 * COUNT
    assert bias[other] > 0.4 * COUNT


def test_edge_before_any_crossing_reports_the_cell_centre() -> None:
    e = EdgeTimingSensing(T, EncoderModel(COUNT), lead=0.5)
    e.reset(3 * COUNT)
    assert e.update(3 * COUNT) == pytest.approx(3.5 * COUNT)


def test_edge_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="edge_window"):
        EdgeTimingSensing(T, EncoderModel(COUNT), window=-1.0)
    with pytest.raises(ValueError, match="foh_lead"):
        EdgeTimingSensing(T, EncoderModel(COUNT), lead=2.0)
    with pytest.raises(ValueError, match="resolution"):
        EncoderModel(0.0)
    with pytest.raises(ValueError, match="encoder_quantiser"):
        EncoderModel(COUNT, "ceil")  # type: ignore[arg-type]


# ---------------------------------------------------------------- kalman


def _simulate_kalman(kf: KalmanSensing, n: int, volts) -> tuple[np.ndarray, ...]:
    """The exact plant under piecewise-constant volts(k), sampled and floor-quantised.

    Returns the estimate and its velocity, the true angle and velocity mid-period (the output
    instant), and the encoder readings."""
    phi, gam = discretise(P, T)
    phi_h, gam_h = discretise(P, T / 2)
    x = np.zeros(2)
    est, vel, true_mid, vel_mid, counts = (np.empty(n) for _ in range(5))
    kf.reset(0.0)
    for k in range(n):
        u = volts(k)
        counts[k] = _floor(float(x[0]))
        est[k] = kf.update(counts[k])
        vel[k] = kf.velocity
        kf.command(u)
        mid = phi_h @ x + gam_h[:, 0] * u
        true_mid[k], vel_mid[k] = mid
        x = phi @ x + gam[:, 0] * u
    return est, vel, true_mid, vel_mid, counts


def test_kalman_tracks_the_plant_within_the_count() -> None:
    w = 2 * math.pi * 2.0

    def volts(k: int) -> float:
        t = (k + 0.5) * T
        return feedforward(P, 0.1 * math.sin(w * t), 0.1 * w * math.cos(w * t), -0.1 * w * w * math.sin(w * t))

    kf = KalmanSensing(T, P, EncoderModel(COUNT))
    est, vel, th, om, counts = _simulate_kalman(kf, 3000, volts)
    # a count is 1.57 mrad: the ZOH of the same samples is up to a count plus the half-period lag off
    # at the output instant; the model-based estimate has an RMS error of a tenth of a count
    e = est[1000:] - th[1000:]
    zoh = counts[1000:] - th[1000:]
    assert float(np.sqrt(np.mean(e * e))) < 0.15 * COUNT
    assert np.max(np.abs(e)) < 0.6 * COUNT < 0.5 * np.max(np.abs(zoh))
    assert np.max(np.abs(vel[1000:] - om[1000:])) < 0.05 * np.max(np.abs(om))


def test_kalman_disturbance_state_absorbs_a_constant_voltage_error() -> None:
    # the plant gets 0.5 V more than the filter is told: with the disturbance state the bias vanishes
    w = 2 * math.pi * 2.0
    phi, gam = discretise(P, T)
    res = {}
    for rate in (0.0, 1.0):
        kf = KalmanSensing(T, P, EncoderModel(COUNT), KalmanConfig(0.1, rate), lead=0.0)
        kf.reset(0.0)
        x = np.zeros(2)
        errs = []
        for k in range(4000):
            u = 1.5 * math.sin(w * k * T)
            errs.append(kf.update(_floor(float(x[0]))) - x[0])
            kf.command(u)
            x = phi @ x + gam[:, 0] * (u + 0.5)
        res[rate] = abs(float(np.mean(errs[2000:])))
    assert res[1.0] < 0.05 * COUNT < res[0.0]


def test_kalman_gain_is_a_stable_observer() -> None:
    kf = KalmanSensing(T, P, EncoderModel(COUNT))
    c = np.array([[1.0, 0.0, 0.0]])
    a_err = (np.eye(3) - np.outer(kf.gain, c)) @ kf.phi      # estimation-error dynamics
    assert np.max(np.abs(np.linalg.eigvals(a_err))) < 1.0


def test_kalman_config_rejects_bad_noise() -> None:
    with pytest.raises(ValueError, match=r"kalman\.input_noise_v"):
        KalmanSensing(T, P, EncoderModel(COUNT), KalmanConfig(0.0, 1.0))
    with pytest.raises(ValueError, match=r"kalman\.disturbance_rate_v"):
        KalmanSensing(T, P, EncoderModel(COUNT), KalmanConfig(0.1, -1.0))


def test_kalman_design_solves_the_same_riccati_equation_as_scipy() -> None:
    """The plain-float design (closed-form ZOH model, doubling Riccati solver) against scipy's
    LAPACK one: the same filter to ~1e-9, not bit for bit (LAPACK's bits depend on the CPU)."""
    import scipy.linalg
    params, cfg, period = PendulumParams(), KalmanConfig(), 0.001
    enc = EncoderModel(2 * math.pi / 4000)
    kf = KalmanSensing(period, params, enc, cfg)
    a, b = (np.array(m, dtype=float) for m in params.matrices())
    m = np.zeros((3, 3))
    m[:2, :2], m[:2, 2] = a, b
    e = scipy.linalg.expm(m * period)
    np.testing.assert_allclose(kf.phi[:2, :2], e[:2, :2], rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(kf.gam[:2], e[:2, 2], rtol=1e-10)
    gam = kf.gam
    q = cfg.input_noise_v ** 2 * np.outer(gam, gam)
    q[2, 2] += cfg.disturbance_rate_v ** 2 * period
    q += 1e-18 * np.eye(3)
    r = np.array([[enc.resolution ** 2 / 12.0]])
    c = np.array([[1.0, 0.0, 0.0]])
    p = scipy.linalg.solve_discrete_are(kf.phi.T, c.T, q, r)
    gain = (p @ c.T / (c @ p @ c.T + r).item()).ravel()
    np.testing.assert_allclose(kf.gain, gain, rtol=1e-9)


def test_kalman_design_has_the_same_bits_whatever_blas_kernels_the_cpu_gets() -> None:
    """A rerun must be bit-identical on any machine. The LAPACK design was not: forcing another
    OpenBLAS kernel set (OPENBLAS_CORETYPE, as another CPU would pick) changed its gain bits."""
    import os
    import subprocess
    import sys
    code = ("import math; from rig.plant import PendulumParams; from rig.sensing.encoder import EncoderModel\n"
            "from rig.sensing.schemes.kalman import KalmanSensing\n"
            "kf = KalmanSensing(0.001, PendulumParams(), EncoderModel(2 * math.pi / 4000))\n"
            "print([v.hex() for v in kf._l + kf._phi + kf._gam + kf._out])")
    bits = set()
    for core in (None, "Prescott", "Sandybridge", "Haswell"):
        env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
        if core:
            env["OPENBLAS_CORETYPE"] = core
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        bits.add(out.stdout)
    assert len(bits) == 1, bits
