"""Tests for rig.sensing: Fig. 3 numbers (measured), holds, low-pass, velocity estimator."""
from __future__ import annotations

import cmath
import math

import numpy as np
import pytest
from scipy import signal

import rig.sensing as sensing
from rig.plant import PendulumParams
from rig.sensing import (
    PAPER_SCHEMES,
    SCHEMES,
    FirstOrderHold,
    SecondOrderLowPass,
    Sensing,
    SensingConfig,
    StateSensing,
    VelocityConfig,
    VelocityEstimator,
    ZeroOrderHold,
    hold_frequency_response,
    hold_frequency_response_analytic,
    make_sensing,
)

T = 1e-3
F_REF = 2.0  # Hz, eq. (7)
COUNT = 2 * math.pi / 4000  # rad per encoder count (0.09 deg)
BUTTER = 1 / math.sqrt(2)


def _phasor(x: np.ndarray, w: float, t: np.ndarray) -> complex:
    """Complex amplitude of the e^{jwt} component (relative to sin) by least squares."""
    basis = np.column_stack((np.sin(w * t), np.cos(w * t)))
    (a, b), *_ = np.linalg.lstsq(basis, x, rcond=None)
    return complex(a, b)


def _steady_gain(update, f_hz: float, settle_s: float = 1.0, cycles: int = 20) -> complex:
    """Run sin(2 pi f kT) through update() and return out/in phasor at the sample instants."""
    w = 2 * math.pi * f_hz
    n_fit = round(cycles / (f_hz * T))  # integer cycles for the test frequencies used
    n_settle = round(settle_s / T)
    k = np.arange(n_settle + n_fit)
    u = np.sin(w * k * T)
    y = np.array([update(float(v)) for v in u])
    t = k[n_settle:] * T
    return _phasor(y[n_settle:], w, t) / _phasor(u[n_settle:], w, t)


def _truncate_sig(x: float) -> tuple[int, int]:
    """(first significant digit with sign, decimal exponent), truncating, as the paper does."""
    e = math.floor(math.log10(abs(x)))
    return int(x / 10.0**e), e


# ---------------------------------------------------------------- Fig. 3 at 2 Hz, T = 1 ms


def test_fig3_zoh_at_2hz_measured() -> None:
    h = hold_frequency_response("zoh", F_REF, T)
    mag, ph = abs(h), cmath.phase(h)
    assert round(mag * 1e6) == 999993  # paper: 0.999993
    assert math.floor(mag * 1e6) == 999993
    assert f"{ph:.0e}" == "-6e-03"  # paper: -6e-3 rad
    assert _truncate_sig(ph) == (-6, -3)
    assert ph == pytest.approx(-2 * math.pi * F_REF * T / 2, abs=1e-12)  # exactly -wT/2


def test_fig3_foh_at_2hz_measured() -> None:
    h = hold_frequency_response("foh", F_REF, T)
    mag, ph = abs(h), cmath.phase(h)
    # true value 1.0000658: the paper's 1.000065 is it truncated to 6 decimals (rounds to ...066)
    assert math.floor(mag * 1e6) == 1000065
    assert round(mag * 1e6) == 1000066
    assert abs(mag - 1.000065) < 1e-6
    # true value -6.614e-7: the paper's -6e-7 is it truncated to 1 s.f. (rounds to -7e-7)
    assert _truncate_sig(ph) == (-6, -7)
    assert f"{ph:.0e}" == "-7e-07"
    x = 2 * math.pi * F_REF * T
    assert ph == pytest.approx(math.atan(x) - x, abs=1e-12)
    # the point of the paper: ~10^4 less phase lag than the ZOH
    ratio = cmath.phase(hold_frequency_response("zoh", F_REF, T)) / ph
    assert 9e3 < ratio < 1e4


@pytest.mark.parametrize("kind", ["zoh", "foh"])
@pytest.mark.parametrize("f_hz", [0.5, 2.0, 10.0, 37.0, 50.0, 125.0])
def test_measured_matches_analytic(kind: str, f_hz: float) -> None:
    meas = hold_frequency_response(kind, f_hz, T)
    ana = hold_frequency_response_analytic(kind, f_hz, T)
    assert abs(meas - ana) < 1e-7


def test_analytic_known_points() -> None:
    # ZOH at Nyquist: |sinc(pi/2)| = 2/pi, phase -pi/2; FOH peaks above 1 near Nyquist
    z = hold_frequency_response_analytic("zoh", 500.0, T)
    assert abs(z) == pytest.approx(2 / math.pi, rel=1e-12)
    assert cmath.phase(z) == pytest.approx(-math.pi / 2, abs=1e-12)
    assert abs(hold_frequency_response_analytic("foh", 400.0, T)) > 1.1
    assert hold_frequency_response_analytic("foh", 0.0, T) == 1


def test_frequency_response_is_measured_from_the_objects(monkeypatch: pytest.MonkeyPatch) -> None:
    # make the FOH object behave like a ZOH: a formula-based implementation would not notice
    monkeypatch.setattr(FirstOrderHold, "reconstruct", lambda self, tau: self._x)
    meas = hold_frequency_response("foh", 10.0, T)
    assert abs(meas - hold_frequency_response_analytic("zoh", 10.0, T)) < 1e-7
    assert abs(meas - hold_frequency_response_analytic("foh", 10.0, T)) > 1e-3


def test_frequency_response_rejects_bad_args() -> None:
    with pytest.raises(ValueError, match="unknown hold kind"):
        hold_frequency_response("zoh+filter", 2.0, T)
    with pytest.raises(ValueError, match="f_hz"):
        hold_frequency_response("zoh", 0.0, T)
    with pytest.raises(ValueError, match="unknown hold kind"):
        hold_frequency_response_analytic("x", 2.0, T)


# ---------------------------------------------------------------- holds


def test_zoh_returns_sample_and_holds_it() -> None:
    z = ZeroOrderHold(T)
    for v in (0.0, 0.1234, -0.5, 3.0):
        assert z.update(v) == v
        assert z.reconstruct(0.0) == v
        assert z.reconstruct(0.9 * T) == v


@pytest.mark.parametrize("lead", [0.0, 0.25, 0.5, 1.0])
def test_foh_extrapolates_a_ramp_exactly(lead: float) -> None:
    x0, slope = 0.2, -3.7  # rad, rad/s
    f = FirstOrderHold(T, lead)
    f.reset(x0)
    for k in range(1, 200):
        got = f.update(x0 + slope * k * T)
        assert got == pytest.approx(x0 + slope * (k + lead) * T, abs=1e-13)
        for frac in (0.0, 0.3, 0.99):
            assert f.reconstruct(frac * T) == pytest.approx(x0 + slope * (k + frac) * T, abs=1e-13)


def test_foh_uses_previous_slope_and_lead_zero_is_zoh() -> None:
    f = FirstOrderHold(T, 0.5)
    f.reset(1.0)
    assert f.update(1.0) == 1.0
    assert f.update(3.0) == pytest.approx(3.0 + 0.5 * (3.0 - 1.0))
    assert f.reconstruct(0.25 * T) == pytest.approx(3.5)
    f0 = FirstOrderHold(T, 0.0)
    f0.reset(1.0)
    assert f0.update(3.0) == 3.0


def test_foh_first_update_without_reset_has_no_spurious_slope() -> None:
    assert FirstOrderHold(T).update(1.0) == 1.0


def test_foh_less_error_than_zoh_on_a_sinusoid() -> None:
    # error against the true signal at the lead point (centre of the hold interval)
    w = 2 * math.pi * F_REF
    z, f = ZeroOrderHold(T), FirstOrderHold(T, 0.5)
    z.reset(0.0), f.reset(0.1 * math.sin(-w * T))
    ez = ef = 0.0
    for k in range(500):
        x = 0.1 * math.sin(w * k * T)
        true_mid = 0.1 * math.sin(w * (k + 0.5) * T)
        ez = max(ez, abs(z.update(x) - true_mid))
        ef = max(ef, abs(f.update(x) - true_mid))
    assert ez == pytest.approx(0.1 * w * T / 2, rel=1e-3)  # first order in wT
    assert ef < 0.1 * (w * T) ** 2  # second order in wT
    assert ef < ez / 100


@pytest.mark.parametrize("lead", [-0.1, 1.5, float("nan")])
def test_foh_rejects_bad_lead(lead: float) -> None:
    with pytest.raises(ValueError, match="foh_lead"):
        FirstOrderHold(T, lead)
    with pytest.raises(ValueError, match="foh_lead"):
        make_sensing("foh", T, SensingConfig(foh_lead=lead))


# ---------------------------------------------------------------- low-pass


def test_lowpass_matches_butterworth_design() -> None:
    lp = SecondOrderLowPass(T, 50.0, BUTTER)
    b, a = signal.butter(2, 50.0, fs=1 / T)
    np.testing.assert_allclose(lp.b, b, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(lp.a, a, rtol=1e-12, atol=1e-15)


def test_lowpass_dc_gain_is_one() -> None:
    lp = SecondOrderLowPass(T, 50.0)
    assert sum(lp.b) / sum(lp.a) == pytest.approx(1.0, abs=1e-12)
    lp.reset(0.0)
    y = [lp.update(1.0) for _ in range(1000)]
    assert y[0] < 0.2  # a real step response, not a pass-through
    assert y[-1] == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("fc", [20.0, 50.0, 200.0])
def test_lowpass_minus_3db_at_cutoff(fc: float) -> None:
    lp = SecondOrderLowPass(T, fc, BUTTER)
    g = _steady_gain(lp.update, fc)
    assert abs(g) == pytest.approx(BUTTER, abs=1e-9)
    assert 20 * math.log10(abs(g)) == pytest.approx(-3.0103, abs=1e-4)
    assert cmath.phase(g) == pytest.approx(-math.pi / 2, abs=1e-9)  # prewarped wn


def test_lowpass_prewarped_natural_frequency_for_other_damping() -> None:
    g = _steady_gain(SecondOrderLowPass(T, 50.0, 1.0).update, 50.0)
    assert abs(g) == pytest.approx(0.5, abs=1e-9)  # 1 / (2 zeta) at wn
    assert cmath.phase(g) == pytest.approx(-math.pi / 2, abs=1e-9)


def test_lowpass_default_passes_reference_and_cuts_high_frequency() -> None:
    cfg = SensingConfig(filter_cutoff_hz=50.0)
    lp = SecondOrderLowPass(T, cfg.filter_cutoff_hz, cfg.filter_damping)
    g_ref = _steady_gain(lp.update, F_REF)
    assert 1.0 - 2e-6 < abs(g_ref) < 1.0  # 1/sqrt(1 + r^4), r = 0.04 (warped)
    assert cmath.phase(g_ref) == pytest.approx(-2 * cfg.filter_damping * F_REF / cfg.filter_cutoff_hz, rel=0.01)
    g_hi = _steady_gain(SecondOrderLowPass(T, cfg.filter_cutoff_hz, cfg.filter_damping).update, 250.0)
    assert abs(g_hi) < 0.04


def test_lowpass_first_update_without_reset_is_steady() -> None:
    lp = SecondOrderLowPass(T, 50.0)
    assert [lp.update(0.7) for _ in range(5)] == pytest.approx([0.7] * 5, abs=1e-14)


@pytest.mark.parametrize("fc", [0.0, -5.0, 500.0, 750.0, float("nan"), float("inf")])
def test_bad_cutoff_rejected(fc: float) -> None:
    with pytest.raises(ValueError, match="filter_cutoff_hz"):
        SecondOrderLowPass(T, fc)
    for scheme in SCHEMES:
        with pytest.raises(ValueError, match="filter_cutoff_hz"):
            make_sensing(scheme, T, SensingConfig(filter_cutoff_hz=fc))


def test_cutoff_just_below_nyquist_accepted() -> None:
    assert SecondOrderLowPass(T, 499.0).cutoff_hz == 499.0


# ---------------------------------------------------------------- make_sensing


def test_schemes_tuple() -> None:
    assert PAPER_SCHEMES == ("zoh", "foh", "zoh+filter", "foh+filter")
    assert SCHEMES == PAPER_SCHEMES + ("edge", "kalman")


@pytest.mark.parametrize("scheme", SCHEMES)
def test_make_sensing_builds_each_scheme(scheme: str) -> None:
    s = make_sensing(scheme, T, resolution=COUNT, plant=PendulumParams())
    assert s.name == scheme
    assert isinstance(s, Sensing)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_reset_gives_steady_state(scheme: str) -> None:
    s = make_sensing(scheme, T, resolution=COUNT, plant=PendulumParams())
    x = 75 * COUNT
    s.reset(x)
    # the encoder-aware schemes report the centre of the (floor) count cell
    centre = x + COUNT / 2 if scheme in ("edge", "kalman") else x
    out = []
    p = PendulumParams()
    hold_v = p.stiffness * centre / p.gain   # model based: at rest there needs this voltage
    if isinstance(s, StateSensing):
        s.command(hold_v)
    for _ in range(300):
        out.append(s.update(x))
        if isinstance(s, StateSensing):
            s.command(hold_v)
    assert out == pytest.approx([centre] * 300, abs=1e-14)


@pytest.mark.parametrize("scheme", ["edge", "kalman"])
def test_encoder_aware_schemes_need_their_model(scheme: str) -> None:
    with pytest.raises(ValueError, match="resolution"):
        make_sensing(scheme, T, plant=PendulumParams())
    if scheme == "kalman":
        with pytest.raises(ValueError, match="plant"):
            make_sensing(scheme, T, resolution=COUNT)


@pytest.mark.parametrize("base", ["zoh", "foh"])
def test_error_placed_filter_is_lag_free_on_the_reference(base: str) -> None:
    # an exactly known reference seen exactly: the error-placed filter returns it unchanged,
    # the angle-placed one lags it
    cfg_e = SensingConfig(filter_cutoff_hz=50.0, filter_input="error", foh_lead=0.0)
    cfg_a = SensingConfig(filter_cutoff_hz=50.0, filter_input="angle", foh_lead=0.0)
    se, sa = make_sensing(f"{base}+filter", T, cfg_e), make_sensing(f"{base}+filter", T, cfg_a)
    se.reset(0.0, 0.0), sa.reset(0.0)
    w = 2 * math.pi * F_REF
    worst_e = worst_a = 0.0
    for k in range(1, 1000):
        r = 0.1 * math.sin(w * k * T)
        worst_e = max(worst_e, abs(se.update(r, r) - r))
        worst_a = max(worst_a, abs(sa.update(r, r) - r))
    assert worst_e < 1e-15
    assert worst_a > 0.1 * 0.05  # ~A * 2 zeta f / fc = 5.7 mrad


def test_error_sourced_velocity_adds_the_exact_reference_velocity() -> None:
    w = 2 * math.pi * F_REF
    ve = VelocityEstimator(T, VelocityConfig(source="error"))
    va = VelocityEstimator(T, VelocityConfig(source="angle"))
    ve.reset(0.0, 0.1 * w, 0.0, 0.1 * w), va.reset(0.0, 0.1 * w)
    err_e = err_a = 0.0
    for k in range(1, 1000):
        t = k * T
        th, thd = 0.1 * math.sin(w * t), 0.1 * w * math.cos(w * t)
        err_e = max(err_e, abs(ve.update(th, th, thd) - thd))
        err_a = max(err_a, abs(va.update(th, th, thd) - thd))
    assert err_e < 1e-12
    assert err_a > 0.5 * 0.1 * w * (F_REF / 40.0)  # lag of the dirty derivative, ~ w A f/fc


@pytest.mark.parametrize("bad", ["x", "ZOH", "foh+", "filter", ""])
def test_make_sensing_rejects_unknown(bad: str) -> None:
    with pytest.raises(ValueError) as exc:
        make_sensing(bad, T)
    assert str(exc.value) == (
        f"unknown sensing scheme {bad!r} (choose from zoh, foh, zoh+filter, foh+filter, edge, kalman)"
    )


def test_make_sensing_rejects_bad_period() -> None:
    with pytest.raises(ValueError, match="period"):
        make_sensing("zoh", 0.0)


def _quantised_reference(n: int) -> list[float]:
    return [COUNT * round(0.1 * math.sin(2 * math.pi * F_REF * k * T) / COUNT) for k in range(n)]


@pytest.mark.parametrize("base", ["zoh", "foh"])
def test_filtered_scheme_is_hold_then_lowpass(base: str) -> None:
    cfg = SensingConfig(filter_cutoff_hz=30.0, filter_damping=0.9, foh_lead=0.3)
    s = make_sensing(f"{base}+filter", T, cfg)
    hold = ZeroOrderHold(T) if base == "zoh" else FirstOrderHold(T, 0.3)
    lp = SecondOrderLowPass(T, 30.0, 0.9)
    s.reset(0.0), hold.reset(0.0), lp.reset(0.0)
    for x in _quantised_reference(700):
        assert s.update(x) == pytest.approx(lp.update(hold.update(x)), abs=1e-15)


def test_filter_smooths_quantisation_steps() -> None:
    xs = _quantised_reference(1000)
    rough = {}
    for scheme in PAPER_SCHEMES:
        s = make_sensing(scheme, T, SensingConfig(filter_cutoff_hz=50.0))
        s.reset(0.0)
        y = np.array([s.update(x) for x in xs])
        # biggest second difference: the signal's own is A w^2 T^2 = 1.6e-5 rad, a count step's is 1 count
        rough[scheme] = float(np.max(np.abs(np.diff(y, 2))))
    assert rough["zoh"] == pytest.approx(COUNT, rel=1e-6)
    assert rough["foh"] > rough["zoh"]  # extrapolating a step makes it bigger
    assert rough["zoh+filter"] < 0.3 * rough["zoh"]
    assert rough["foh+filter"] < 0.3 * rough["foh"]


# ---------------------------------------------------------------- velocity estimator


def test_velocity_ramp_converges_to_slope() -> None:
    v = 0.8
    est = VelocityEstimator(T, VelocityConfig())
    est.reset(0.0)
    out = [est.update(v * k * T) for k in range(1, 301)]
    assert 0.0 < out[0] < 0.5 * v  # filtered, not a raw difference
    assert out[-1] == pytest.approx(v, abs=1e-12)


def test_velocity_reset_with_velocity_has_no_transient() -> None:
    v = -1.3
    est = VelocityEstimator(T)
    est.reset(0.05, v)
    assert [est.update(0.05 + v * k * T) for k in range(1, 50)] == pytest.approx([v] * 49, abs=1e-12)


def _velocity_gain(f_hz: float, fc: float) -> complex:
    """Estimated / true velocity phasor for sin(2 pi f t)."""
    est = VelocityEstimator(T, VelocityConfig(cutoff_hz=fc))
    est.reset(0.0, 2 * math.pi * f_hz)
    g_pos = _steady_gain(est.update, f_hz)  # velocity estimate / angle
    return g_pos / complex(0.0, 2 * math.pi * f_hz)  # / (jw): relative to true velocity


@pytest.mark.parametrize("f_hz", [2.0, 10.0, 40.0])
def test_velocity_sinusoid_phase_lag(f_hz: float) -> None:
    fc = VelocityConfig().cutoff_hz
    g = _velocity_gain(f_hz, fc)
    # Tustin with prewarp: lag = atan(tan(wT/2) / tan(wcT/2)), ~ atan(f/fc) at low f
    expected = -math.atan(math.tan(math.pi * f_hz * T) / math.tan(math.pi * fc * T))
    assert cmath.phase(g) == pytest.approx(expected, abs=1e-9)
    assert cmath.phase(g) == pytest.approx(-math.atan(f_hz / fc), abs=2e-3)
    tustin_d = 2 / T * math.tan(math.pi * f_hz * T) / (2 * math.pi * f_hz)  # Tustin differentiator gain
    assert abs(g) == pytest.approx(tustin_d * math.cos(expected), rel=1e-9)


def test_velocity_lag_is_45_degrees_at_cutoff() -> None:
    assert cmath.phase(_velocity_gain(40.0, 40.0)) == pytest.approx(-math.pi / 4, abs=1e-9)
    assert cmath.phase(_velocity_gain(20.0, 20.0)) == pytest.approx(-math.pi / 4, abs=1e-9)


def test_velocity_smooths_quantised_difference() -> None:
    xs = _quantised_reference(1000)
    raw = np.diff(xs) / T
    assert np.max(np.abs(np.diff(raw))) == pytest.approx(COUNT / T, rel=1e-9)  # 1.57 rad/s steps
    est = VelocityEstimator(T)
    est.reset(xs[0], 0.1 * 2 * math.pi * F_REF)
    v = np.array([est.update(x) for x in xs[1:]])
    # a count step moves the estimate by b0*T = 2 wa / (2 fs + wa) = 0.22 of the raw jump at most
    b0T = est.b[0] * T
    assert b0T == pytest.approx(0.2236, abs=1e-3)
    assert np.max(np.abs(np.diff(v))) < (b0T + 0.02) * COUNT / T


def test_velocity_rejects_bad_cutoff() -> None:
    for fc in (0.0, 500.0, float("nan")):
        with pytest.raises(ValueError, match="cutoff_hz"):
            VelocityEstimator(T, VelocityConfig(cutoff_hz=fc))


def test_no_module_level_mutable_state() -> None:
    mutable = (list, dict, set, bytearray, np.ndarray)
    assert not [n for n, v in vars(sensing).items() if not n.startswith("__") and isinstance(v, mutable)]


def test_measured_response_at_incommensurate_frequency() -> None:
    # f*T irrational: no whole-cycle record exists, the fit still agrees to the documented ~1e-5
    for kind in ("zoh", "foh"):
        f = 10 * math.e
        assert abs(hold_frequency_response(kind, f, T) - hold_frequency_response_analytic(kind, f, T)) < 2e-5
