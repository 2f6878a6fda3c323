"""Building blocks of the sensing schemes, on plain Python floats (no per-tick numpy allocation),
so they can sit inside a hard-real-time loop: the holds, the second-order low-pass, a hold
followed by the low-pass, the velocity estimator, and the closed-form coefficient designs
that the loop model (rig/analysis/margins.py) uses too.

The paper (sections 2-3, Fig. 3, Fig. 6-7, Table 2) compares four ways of turning the
quantised encoder sample ``theta_A/D`` into the angle used by the control law:

* ``zoh``         - use the latest sample as is (held over the period: lag ~ T/2);
* ``foh``         - causal first-order hold: extrapolate the slope of the last two samples,
                    which cancels most of the ZOH phase lag at low frequency;
* ``zoh+filter``, ``foh+filter`` - the hold output through a 2nd-order low-pass that
                    smooths the encoder's count-quantisation steps.

Each is declared by its own module under rig/sensing/schemes/ from these blocks.  Coefficients
are designed once, at construction.  A ``VelocityEstimator`` (Tustin-discretised dirty
derivative) supplies the ``theta_dot`` part of the state feedback.

Where the low-pass and the differentiator sit is a choice (``filter_input``, velocity
``source``): on the sensed angle (the paper's Fig. 5: their lag then acts on the whole 2 Hz
motion) or on the tracking error reference - angle (their lag acts only on the small error;
the reference itself is known exactly).  ``update`` therefore takes the reference at the
output instant; with ``reference = 0`` both placements are the same filter.

numpy is imported where a design runs (at construction), not here: listing the schemes must
not pay for it. The designs use rig.sensing.bilinear (scipy's arithmetic without scipy.signal's import).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from typing import TYPE_CHECKING

from rig.sensing.base import Placement

if TYPE_CHECKING:
    from rig.sensing.base import SensingConfig

__all__ = [
    "ZeroOrderHold",
    "FirstOrderHold",
    "SecondOrderLowPass",
    "FilteredSensing",
    "VelocityConfig",
    "VelocityEstimator",
    "lowpass2_coefficients",
    "derivative_coefficients",
    "check_period",
    "check_cutoff",
]


def check_period(period: float) -> float:
    period = float(period)
    if not (period > 0.0 and math.isfinite(period)):
        raise ValueError(f"period must be a positive finite number of seconds, got {period!r}")
    return period


def check_cutoff(cutoff_hz: float, period: float, name: str) -> float:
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
        self.period = check_period(period)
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
        self.period = check_period(period)
        lead = float(lead)
        if not (0.0 <= lead <= 1.0):
            raise ValueError(f"foh_lead must be in [0, 1] (fraction of the period), got {lead!r}")
        self.lead = lead
        self._inv_period = 1.0 / self.period
        self._tau_out = lead * self.period
        self._lead_fraction = self._tau_out * self._inv_period
        self._x = 0.0
        self._x_prev = 0.0
        self._primed = False

    def reset(self, angle: float, reference: float = 0.0) -> None:
        self._x = self._x_prev = float(angle)
        self._primed = True

    def update(self, angle: float, reference: float = 0.0) -> float:
        if not self._primed:
            self.reset(angle)
        self._x_prev = x_prev = self._x
        self._x = x = float(angle)
        return x + (x - x_prev) * self._lead_fraction      # reconstruct(tau_out), inline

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
        self.period = check_period(period)
        self.cutoff_hz = check_cutoff(cutoff_hz, self.period, "filter_cutoff_hz")
        damping = float(damping)
        if not (damping > 0.0 and math.isfinite(damping)):
            raise ValueError(f"filter_damping must be > 0, got {damping!r}")
        self.damping = damping
        # scipy's design (its arithmetic, rig.sensing.bilinear), as every session so far was run with:
        # the closed form above agrees to ~1e-16, but replay --rerun must reproduce it bit for bit
        import numpy as np                # lazy: a config check must not pay numpy's import
        from rig.sensing.bilinear import bilinear
        fs = 1.0 / self.period
        wa = 2.0 * fs * math.tan(math.pi * self.cutoff_hz * self.period)
        b, a = bilinear([wa * wa], [1.0, 2.0 * damping * wa, wa * wa], fs=fs)
        b = np.asarray(b, dtype=float) / a[0]
        a = np.asarray(a, dtype=float) / a[0]
        self.b: tuple[float, float, float] = (float(b[0]), float(b[1]), float(b[2]))
        self.a: tuple[float, float, float] = (1.0, float(a[1]), float(a[2]))
        self._b0, self._b1, self._b2 = self.b
        self._a1, self._a2 = self.a[1], self.a[2]
        # left to right, as sum() did up to Python 3.11 (3.12's compensated float sum would give
        # other bits, and a rerun on another Python would differ)
        self._dc_gain = (self.b[0] + self.b[1] + self.b[2]) / (self.a[0] + self.a[1] + self.a[2])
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

    def retune(self, cutoff_hz: float) -> None:
        """New cutoff (online tuning), bumpless: the state is re-primed at the level it stands for
        (for transposed direct form II with unit DC gain, s1 = (1 − b0)·y in steady state)."""
        level = self._s1 / (1.0 - self._b0)
        new = SecondOrderLowPass(self.period, cutoff_hz, self.damping)
        self.cutoff_hz, self.b, self.a = new.cutoff_hz, new.b, new.a
        self._b0, self._b1, self._b2, self._a1, self._a2, self._dc_gain = \
            new._b0, new._b1, new._b2, new._a1, new._a2, new._dc_gain
        if self._primed:
            self.reset(level)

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
        self.period = check_period(period)
        self.cutoff_hz = check_cutoff(cfg.cutoff_hz, self.period, "cutoff_hz")
        if cfg.source not in ("angle", "error"):
            raise ValueError(f"velocity source must be angle or error, got {cfg.source!r}")
        self.source = cfg.source
        self._on_error = cfg.source == "error"
        # v[k] = -a1 v[k-1] + b0 x[k] + b1 x[k-1], with b1 = -b0 (pure derivative numerator)
        import numpy as np
        from rig.sensing.bilinear import bilinear    # lazy, and scipy's arithmetic for bit-identical reruns (see above)
        fs = 1.0 / self.period
        wa = 2.0 * fs * math.tan(math.pi * self.cutoff_hz * self.period)
        b, a = bilinear([wa, 0.0], [1.0, wa], fs=fs)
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

    def retune(self, cutoff_hz: float) -> None:
        """New cutoff (online tuning); the state (previous input and output) carries over, so the
        estimate is continuous."""
        new = VelocityEstimator(self.period, VelocityConfig(cutoff_hz=cutoff_hz, source=self.source))
        self.cutoff_hz, self.b, self.a, self._b0, self._a1 = new.cutoff_hz, new.b, new.a, new._b0, new._a1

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


def make_lowpass(period: float, cfg: "SensingConfig") -> SecondOrderLowPass:
    """The low-pass a ``+filter`` scheme runs, from the ``sensing`` tunables."""
    return SecondOrderLowPass(period, cfg.filter_cutoff_hz, cfg.filter_damping)


def lowpass_stage(hold_stage: tuple, period: float, cfg: "SensingConfig") -> tuple:
    """A hold's loop-model stage (num, den) times the low-pass's, for a ``+filter`` scheme's
    ``loop_stage`` (the closed-form design, which agrees with the scipy one to ~1e-16)."""
    import numpy as np
    s_num, s_den = hold_stage
    b, a = lowpass2_coefficients(period, cfg.filter_cutoff_hz, cfg.filter_damping)
    return np.polymul(s_num, b), np.polymul(s_den, a)
