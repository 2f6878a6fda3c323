"""Sensing stage of the 1 kHz control loop: ZOH / FOH reconstruction, optional low-pass.

The paper (sections 2-3, Fig. 3, Fig. 6-7, Table 2) compares four ways of turning the
quantised encoder sample ``theta_A/D`` into the angle used by the control law:

* ``zoh``         - use the latest sample as is (held over the period: lag ~ T/2);
* ``foh``         - causal first-order hold: extrapolate the slope of the last two samples,
                    which cancels most of the ZOH phase lag at low frequency;
* ``zoh+filter``, ``foh+filter`` - the hold output through a 2nd-order low-pass that
                    smooths the encoder's count-quantisation steps.

Every stage runs sample by sample on plain Python floats (no per-tick numpy allocation) so
it can sit inside a hard-real-time loop.  Coefficients are designed once, at construction, by
the closed-form Tustin designs below (``lowpass2_coefficients``, ``derivative_coefficients``),
which the loop model (rig/study/margins.py) uses too.  ``hold_frequency_response`` *measures* the holds' frequency response (the
Fig. 3 numbers) by running the real objects; the closed form is kept only as a cross-check.

A ``VelocityEstimator`` (Tustin-discretised dirty derivative) supplies the ``theta_dot``
part of the state feedback.

Beyond the paper, rig/estimators.py adds ``edge`` (count-transition timing) and ``kalman``
(a model-based observer); both are built here by ``make_sensing`` like the other four.

Where the low-pass and the differentiator sit is a choice (``filter_input``, velocity
``source``): on the sensed angle (the paper's Fig. 5: their lag then acts on the whole 2 Hz
motion) or on the tracking error reference - angle (their lag acts only on the small error;
the reference itself is known exactly).  ``update`` therefore takes the reference at the
output instant; with ``reference = 0`` both placements are the same filter.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, Literal, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from rig.sim_device.plant import PendulumParams

__all__ = [
    "SCHEMES",
    "PAPER_SCHEMES",
    "StateSensing",
    "SensingConfig",
    "Sensing",
    "ZeroOrderHold",
    "FirstOrderHold",
    "SecondOrderLowPass",
    "FilteredSensing",
    "make_sensing",
    "hold_frequency_response",
    "hold_frequency_response_analytic",
    "VelocityConfig",
    "VelocityEstimator",
]

PAPER_SCHEMES: tuple[str, ...] = ("zoh", "foh", "zoh+filter", "foh+filter")
SCHEMES: tuple[str, ...] = PAPER_SCHEMES + ("edge", "kalman")
Placement = Literal["angle", "error"]


@dataclass(frozen=True)
class SensingConfig:
    """Tunables of the sensing stage.

    ``filter_cutoff_hz = 200``: the filter sits inside the feedback loop, so its phase lag at
    the loop's ~17 Hz gain crossover comes straight off the phase margin: 200 Hz costs 6 deg
    of the unfiltered 46 deg (100 Hz: 14, 50 Hz: 28; 25 Hz makes the loop unstable - see
    rig/study/margins.py).  It still rolls off at -40 dB/decade above 200 Hz (a zero at
    Nyquist), rounding the 0.09 deg count steps and the FOH's extrapolated jumps over ~1 ms.
    ``filter_damping = 0.7071``: Butterworth, maximally flat pass band, no overshoot peak.
    ``foh_lead = 0.5``: the command computed this tick is applied over the next hold
    interval, so evaluating the extrapolation at its centre best matches what the plant sees
    on average (0 = sample instant = ZOH value, 1 = predict the next sample); the ``edge``
    and ``kalman`` estimators use the same lead.
    ``filter_input = "error"``: filter reference - angle, so the filter's lag does not act on
    the known reference (``angle``, the paper's placement, lags the 2 Hz motion by
    ~2 zeta f/fc: 0.057 rad at 50 Hz, a 5.7 % peak-to-peak error by construction).
    ``encoder_quantiser``: the encoder's count convention (``edge``/``kalman`` need it).
    ``kalman_*``: the noise model of the ``kalman`` scheme (rig/estimators.KalmanConfig).
    ``edge_window``: how far back (periods) the ``edge`` scheme fits crossings (at least 3).
    """

    filter_cutoff_hz: float = 200.0
    filter_damping: float = 0.7071
    foh_lead: float = 0.5
    filter_input: Placement = "error"
    encoder_quantiser: Literal["floor", "round"] = "floor"
    kalman_input_noise_v: float = 0.1
    kalman_disturbance_rate_v: float = 1.0
    edge_window: float = 20.0


@runtime_checkable
class Sensing(Protocol):
    """One sensing scheme: one encoder sample in per tick, one sensed angle out."""

    name: str

    def reset(self, angle: float, reference: float = 0.0) -> None:
        """Start from rest at ``angle`` (filters at steady state, FOH previous sample = angle)."""
        ...

    def update(self, angle: float, reference: float = 0.0) -> float:
        """Consume this tick's sample, return the sensed angle for this tick.

        ``reference``: the reference angle at the output instant; only an error-placed
        filter uses it.
        """
        ...


@runtime_checkable
class StateSensing(Sensing, Protocol):
    """A model-based scheme: it estimates the velocity too and must be told the command."""

    velocity: float

    def command(self, voltage: float) -> None:
        """The voltage sent this tick (after the clamp)."""
        ...


def _check_period(period: float) -> float:
    period = float(period)
    if not (period > 0.0 and math.isfinite(period)):
        raise ValueError(f"period must be a positive finite number of seconds, got {period!r}")
    return period


def _check_cutoff(cutoff_hz: float, period: float, name: str) -> float:
    """Reject cutoffs the bilinear design cannot realise (<= 0 or >= Nyquist)."""
    nyquist = 0.5 / period
    cutoff_hz = float(cutoff_hz)
    if not (0.0 < cutoff_hz < nyquist):  # also rejects NaN
        raise ValueError(
            f"{name} must be > 0 and < the Nyquist frequency {nyquist:g} Hz "
            f"(period {period:g} s), got {cutoff_hz!r}"
        )
    return cutoff_hz


class ZeroOrderHold:
    """ZOH: the sample is held for the whole period (eq. 5); adds ~T/2 of delay."""

    name = "zoh"

    def __init__(self, period: float) -> None:
        self.period = _check_period(period)
        self._x = 0.0
        self._primed = False

    def reset(self, angle: float, reference: float = 0.0) -> None:
        self._x = float(angle)
        self._primed = True

    def update(self, angle: float, reference: float = 0.0) -> float:
        self._x = float(angle)
        self._primed = True
        return self._x

    def reconstruct(self, tau: float) -> float:
        """Continuous reconstruction ``tau`` in [0, T) after the latest sample: x[k]."""
        return self._x


class FirstOrderHold:
    """Causal (extrapolating) FOH: x[k] + (x[k] - x[k-1]) * tau / T.

    This is the paper's implementation (Fig. 6): the slope of the previous ZOH step is used
    to estimate the signal during the current step, which removes the first-order part of
    the ZOH lag at the cost of a gain peak near Nyquist.  The first update after
    construction (without ``reset``) primes the hold so no spurious slope from 0 appears.
    """

    name = "foh"

    def __init__(self, period: float, lead: float = 0.5) -> None:
        self.period = _check_period(period)
        lead = float(lead)
        if not (0.0 <= lead <= 1.0):
            raise ValueError(f"foh_lead must be in [0, 1] (fraction of the period), got {lead!r}")
        self.lead = lead
        self._inv_period = 1.0 / self.period
        self._tau_out = lead * self.period
        self._x = 0.0
        self._x_prev = 0.0
        self._primed = False

    def reset(self, angle: float, reference: float = 0.0) -> None:
        self._x = self._x_prev = float(angle)
        self._primed = True

    def update(self, angle: float, reference: float = 0.0) -> float:
        if not self._primed:
            self.reset(angle)
        self._x_prev = self._x
        self._x = float(angle)
        return self.reconstruct(self._tau_out)

    def reconstruct(self, tau: float) -> float:
        """Continuous reconstruction ``tau`` in [0, T) after the latest sample."""
        return self._x + (self._x - self._x_prev) * (tau * self._inv_period)


def lowpass2_coefficients(period: float, cutoff_hz: float, damping: float
                          ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Tustin (prewarped at the cutoff) of wn^2 / (s^2 + 2 zeta wn s + wn^2): (b, a), a[0] = 1.

    With s = c (z - 1)/(z + 1), c = 2/T, and wa the prewarped wn, the denominator is
    c^2 (z-1)^2 + 2 zeta wa c (z^2 - 1) + wa^2 (z+1)^2 and the numerator wa^2 (z+1)^2.
    """
    c = 2.0 / period
    wa = c * math.tan(math.pi * cutoff_hz * period)   # the analogue wn the bilinear map sends onto the cutoff
    a0 = c * c + 2.0 * damping * wa * c + wa * wa
    g = wa * wa / a0
    return (g, 2.0 * g, g), (1.0, 2.0 * (wa * wa - c * c) / a0, (c * c - 2.0 * damping * wa * c + wa * wa) / a0)


def derivative_coefficients(period: float, cutoff_hz: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """Tustin (prewarped at the cutoff) of the dirty derivative wc s / (s + wc): (b, a), a[0] = 1."""
    c = 2.0 / period
    wa = c * math.tan(math.pi * cutoff_hz * period)
    b0 = wa * c / (c + wa)
    return (b0, -b0), (1.0, (wa - c) / (c + wa))


class SecondOrderLowPass:
    """wn^2 / (s^2 + 2 zeta wn s + wn^2), wn = 2 pi cutoff, Tustin with prewarping at wn.

    Prewarping makes the discrete filter hit the analogue response exactly at the cutoff
    (-3 dB there for zeta = 1/sqrt(2), i.e. identical to ``scipy.signal.butter(2, fc, fs)``).
    Runs as direct form II transposed on plain floats.
    """

    name = "lowpass2"

    def __init__(self, period: float, cutoff_hz: float, damping: float = 0.7071) -> None:
        self.period = _check_period(period)
        self.cutoff_hz = _check_cutoff(cutoff_hz, self.period, "filter_cutoff_hz")
        damping = float(damping)
        if not (damping > 0.0 and math.isfinite(damping)):
            raise ValueError(f"filter_damping must be > 0, got {damping!r}")
        self.damping = damping
        # scipy's design, as every session so far was run with: the closed form above agrees to
        # ~1e-16, but replay --rerun of a logged session must reproduce it bit for bit
        from scipy import signal          # lazy: a config check must not pay scipy's import
        fs = 1.0 / self.period
        wa = 2.0 * fs * math.tan(math.pi * self.cutoff_hz * self.period)
        b, a = signal.bilinear([wa * wa], [1.0, 2.0 * damping * wa, wa * wa], fs=fs)
        b = np.asarray(b, dtype=float) / a[0]
        a = np.asarray(a, dtype=float) / a[0]
        self.b: tuple[float, float, float] = (float(b[0]), float(b[1]), float(b[2]))
        self.a: tuple[float, float, float] = (1.0, float(a[1]), float(a[2]))
        self._b0, self._b1, self._b2 = self.b
        self._a1, self._a2 = self.a[1], self.a[2]
        self._dc_gain = sum(self.b) / sum(self.a)
        self._s1 = 0.0
        self._s2 = 0.0
        self._primed = False

    def reset(self, value: float) -> None:
        """Set the states to the steady state for a constant input ``value``."""
        u = float(value)
        y = self._dc_gain * u
        self._s2 = self._b2 * u - self._a2 * y
        self._s1 = self._b1 * u - self._a1 * y + self._s2
        self._primed = True

    def update(self, value: float) -> float:
        u = float(value)
        if not self._primed:
            self.reset(u)
        y = self._b0 * u + self._s1
        self._s1 = self._b1 * u - self._a1 * y + self._s2
        self._s2 = self._b2 * u - self._a2 * y
        return y


class FilteredSensing:
    """A hold followed by the low-pass: the paper's "ZOH+Filter" / "FOH+Filter" (Fig. 7).

    ``placement = "error"`` filters reference - hold output instead and adds the reference
    back (reference - F(reference - hold)): same smoothing of the count steps and same lag
    on the tracking error, but no lag of the known reference motion.
    """

    def __init__(self, hold: ZeroOrderHold | FirstOrderHold, lowpass: SecondOrderLowPass,
                 placement: Placement = "angle") -> None:
        if placement not in ("angle", "error"):
            raise ValueError(f"filter_input must be angle or error, got {placement!r}")
        self.hold = hold
        self.lowpass = lowpass
        self.placement = placement
        self._on_error = placement == "error"
        self.name = f"{hold.name}+filter"

    def reset(self, angle: float, reference: float = 0.0) -> None:
        self.hold.reset(angle)
        self.lowpass.reset(reference - angle if self._on_error else angle)

    def update(self, angle: float, reference: float = 0.0) -> float:
        h = self.hold.update(angle)
        if self._on_error:
            return reference - self.lowpass.update(reference - h)
        return self.lowpass.update(h)


def make_sensing(scheme: str, period: float, cfg: SensingConfig = SensingConfig(), *,
                 resolution: float | None = None, plant: "PendulumParams | None" = None) -> Sensing:
    """Build one of ``SCHEMES``.

    The filter settings are validated for every scheme, not only the filtered ones: one
    config is normally swept over all schemes (Table 2), so a bad cutoff is a bug even when
    the current scheme would not use it.  ``edge`` needs the encoder ``resolution`` (rad per
    count); ``kalman`` needs it and the ``plant`` parameters of eq. 8.
    """
    if scheme not in SCHEMES:
        raise ValueError(f"unknown sensing scheme {scheme!r} (choose from {', '.join(SCHEMES)})")
    period = _check_period(period)
    _check_cutoff(cfg.filter_cutoff_hz, period, "filter_cutoff_hz")
    if scheme in ("edge", "kalman"):
        # lazy: estimators imports this module's checks
        from .estimators import EdgeTimingSensing, EncoderModel, KalmanConfig, KalmanSensing
        if resolution is None:
            raise ValueError(f"sensing scheme {scheme!r} needs the encoder resolution (rad per count)")
        encoder = EncoderModel(float(resolution), cfg.encoder_quantiser)
        if scheme == "edge":
            return EdgeTimingSensing(period, encoder, cfg.foh_lead, cfg.edge_window)
        if plant is None:
            raise ValueError("sensing scheme 'kalman' needs the plant parameters (rig.yaml)")
        return KalmanSensing(period, plant, encoder,
                             KalmanConfig(cfg.kalman_input_noise_v, cfg.kalman_disturbance_rate_v),
                             cfg.foh_lead)
    base = scheme.split("+")[0]
    hold: ZeroOrderHold | FirstOrderHold = (
        ZeroOrderHold(period) if base == "zoh" else FirstOrderHold(period, cfg.foh_lead)
    )
    if not scheme.endswith("+filter"):
        return hold
    return FilteredSensing(
        hold, SecondOrderLowPass(period, cfg.filter_cutoff_hz, cfg.filter_damping), cfg.filter_input
    )


def _make_hold(kind: str, period: float) -> ZeroOrderHold | FirstOrderHold:
    if kind == "zoh":
        return ZeroOrderHold(period)
    if kind == "foh":
        return FirstOrderHold(period)
    raise ValueError(f"unknown hold kind {kind!r} (choose from zoh, foh)")


def _record_periods(f_hz: float, period: float, cycles: int, max_periods: int) -> int:
    """Whole periods to record: a whole number of input cycles when f*T is rational enough.

    Over such a record both the sampled input and the hold output are exactly periodic, so
    the images of the hold (at m/T +- f) are orthogonal to the fundamental and do not leak.
    """
    ft = f_hz * period
    frac = Fraction(ft).limit_denominator(max_periods)
    if frac.numerator > 0 and abs(float(frac) - ft) <= 1e-12 * ft:
        per_block = frac.denominator  # periods holding frac.numerator whole cycles
        blocks = max(1, min(math.ceil(cycles / frac.numerator), max_periods // per_block))
        return per_block * blocks
    return max(1, round(cycles / ft))  # fallback: nearest whole cycles, slight leakage


def hold_frequency_response(
    kind: str, f_hz: float, period: float, oversample: int = 1000, cycles: int = 4
) -> complex:
    """Measured complex gain of the hold's continuous reconstruction at ``f_hz``.

    Samples of sin(2 pi f t) go through the real hold object, whose ``reconstruct`` is
    evaluated at ``oversample`` midpoints inside every period (one vectorised call per
    period), and the fundamental of that continuous signal is divided by that of the input
    on the same grid (least-squares sin/cos fit, which is a DFT here).  The record is at
    least ``cycles`` input cycles of whole periods, extended so it holds a whole number of
    cycles when f*T is a fraction with denominator <= 10000 (e.g. any integer Hz at 1 kHz);
    then the result is exact up to the midpoint quadrature error O((w T / oversample)^2),
    ~7e-12 at 2 Hz.  Otherwise leakage from the hold's images limits it to ~1e-5.
    The hold starts in its periodic steady state (previous sample = x(-T)).
    """
    hold = _make_hold(kind, period)
    period = hold.period
    f_hz = float(f_hz)
    if not (f_hz > 0.0 and math.isfinite(f_hz)):
        raise ValueError(f"f_hz must be > 0, got {f_hz!r}")
    oversample = int(oversample)
    if oversample < 2:
        raise ValueError(f"oversample must be >= 2, got {oversample}")
    cycles = int(cycles)
    if cycles < 1:
        raise ValueError(f"cycles must be >= 1, got {cycles}")
    n_periods = _record_periods(f_hz, period, cycles, max_periods=10_000)
    w = 2.0 * math.pi * f_hz
    taus = (np.arange(oversample) + 0.5) * (period / oversample)

    hold.reset(math.sin(-w * period))
    recon = np.empty((n_periods, oversample))
    for k in range(n_periods):
        hold.update(math.sin(w * k * period))
        recon[k, :] = hold.reconstruct(taus)  # type: ignore[arg-type]  # ndarray of taus

    t = (np.arange(n_periods)[:, None] * period + taus[None, :]).ravel()
    s, c = np.sin(w * t), np.cos(w * t)
    gram = np.array([[s @ s, s @ c], [s @ c, c @ c]])
    # a*sin + b*cos = Im{(a + j b) e^{jwt}}: phasor a + j b, relative to sin
    a_out, b_out = np.linalg.solve(gram, np.array([s @ recon.ravel(), c @ recon.ravel()]))
    a_ref, b_ref = np.linalg.solve(gram, np.array([s @ s, c @ s]))
    return complex(a_out, b_out) / complex(a_ref, b_ref)


def hold_frequency_response_analytic(kind: str, f_hz: float, period: float) -> complex:
    """Closed form, for cross-checking the measurement only.

    ZOH: (1 - e^{-jwT}) / (jwT).  Causal extrapolating FOH: (1 + jwT) ((1 - e^{-jwT}) / (jwT))^2.
    """
    if kind not in ("zoh", "foh"):
        raise ValueError(f"unknown hold kind {kind!r} (choose from zoh, foh)")
    x = 2.0 * math.pi * float(f_hz) * _check_period(period)
    if x == 0.0:
        return 1.0 + 0.0j
    zoh = (1.0 - complex(math.cos(x), -math.sin(x))) / complex(0.0, x)
    return zoh if kind == "zoh" else complex(1.0, x) * zoh * zoh


@dataclass(frozen=True)
class VelocityConfig:
    """Velocity-estimator tunables.

    ``cutoff_hz = 40``: a backward difference of a 4000-count encoder at 1 kHz moves in
    steps of (2 pi / 4000) / 1 ms = 1.57 rad/s, about the size of the 2 Hz reference's
    peak velocity (1.26 rad/s), so it must be low-passed.  40 Hz is 20x the reference
    (phase lag atan(2/40) = 0.05 rad) and 12.5x below Nyquist.
    It is also what keeps the loop's phase margin: 46 deg at 40 Hz, 32 at 20 Hz, 17 at 10 Hz.
    ``source = "error"``: differentiate angle - reference and add the reference's exact
    velocity back, so the filter's lag acts only on the tracking error; differentiating the
    angle (``angle``) lags the 2 Hz velocity by atan(f/fc) and feeds K2 (w/wc) w A = 1.45 V
    of spurious feedback at K2 = 23 V s/rad.  Same count noise either way.
    """

    cutoff_hz: float = 40.0
    source: Placement = "error"


class VelocityEstimator:
    """Dirty derivative wc s / (s + wc) of the sensed angle, Tustin with prewarping at wc.

    Tustin keeps the differentiator free of the half-sample delay a backward difference has,
    and the prewarp puts the discrete -45 deg point exactly at the cutoff.  A ramp of slope
    v gives exactly v in steady state.  Plain float state.  With ``source = "error"`` the
    filter runs on angle - reference and the reference velocity is added back.
    """

    def __init__(self, period: float, cfg: VelocityConfig = VelocityConfig()) -> None:
        self.period = _check_period(period)
        self.cutoff_hz = _check_cutoff(cfg.cutoff_hz, self.period, "cutoff_hz")
        if cfg.source not in ("angle", "error"):
            raise ValueError(f"velocity source must be angle or error, got {cfg.source!r}")
        self.source = cfg.source
        self._on_error = cfg.source == "error"
        # v[k] = -a1 v[k-1] + b0 x[k] + b1 x[k-1], with b1 = -b0 (pure derivative numerator)
        from scipy import signal          # lazy, and scipy's design for bit-identical reruns (see above)
        fs = 1.0 / self.period
        wa = 2.0 * fs * math.tan(math.pi * self.cutoff_hz * self.period)
        b, a = signal.bilinear([wa, 0.0], [1.0, wa], fs=fs)
        b = np.asarray(b, dtype=float) / a[0]
        a = np.asarray(a, dtype=float) / a[0]
        self.b: tuple[float, float] = (float(b[0]), float(b[1]))
        self.a: tuple[float, float] = (1.0, float(a[1]))
        self._b0 = self.b[0]
        self._a1 = self.a[1]
        self._x_prev = 0.0
        self._v = 0.0
        self._primed = False

    def reset(self, angle: float, velocity: float = 0.0, ref_angle: float = 0.0,
              ref_velocity: float = 0.0) -> None:
        """Steady state for a ramp through ``angle`` with slope ``velocity``."""
        if self._on_error:
            self._x_prev = float(angle) - ref_angle
            self._v = float(velocity) - ref_velocity
        else:
            self._x_prev = float(angle)
            self._v = float(velocity)
        self._primed = True

    def update(self, angle: float, ref_angle: float = 0.0, ref_velocity: float = 0.0) -> float:
        """Velocity estimate; the reference (angle, velocity) is used only with source error."""
        if not self._primed:
            self.reset(angle, ref_velocity if self._on_error else 0.0, ref_angle, ref_velocity)
        if self._on_error:
            x = float(angle) - ref_angle
            self._v = self._b0 * (x - self._x_prev) - self._a1 * self._v
            self._x_prev = x
            return ref_velocity + self._v
        x = float(angle)
        self._v = self._b0 * (x - self._x_prev) - self._a1 * self._v
        self._x_prev = x
        return self._v
