"""Two sensing estimators beyond the paper's four schemes (selectable like them, ``--sensing``).

* ``edge``   - count-transition timing.  A count change says the true angle crossed a known
               cell boundary during the last period; the slope between the last two crossings
               (their times refined with the previous slope) gives a sub-count angle estimate
               between transitions, kept inside the current count cell.  Needs only the
               encoder's resolution and quantiser convention, no plant model.
* ``kalman`` - a steady-state Kalman filter on the ZOH-discretised plant of eq. 8, driven by
               the voltage actually commanded (the loop calls ``command``), measuring the count
               cell centre with the uniform quantisation variance Delta^2/12.  It estimates the
               angle *and* the velocity, so the loop uses its velocity instead of the dirty
               derivative.  A third state, an input-voltage disturbance modelled as a random
               walk, absorbs model error (friction, parameter error) without a bias.

Both output their estimate ``lead`` of a period after the sample (the centre of the hold
interval over which the command acts), like the FOH.  Per-tick work is plain floats.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg

from sim_device.plant import PendulumParams

Quantiser = Literal["floor", "round"]


@dataclass(frozen=True)
class EncoderModel:
    """What the rig knows of its encoder: rad per count and how counts relate to the angle.

    ``floor``: count n means n*res <= theta < (n+1)*res (an incremental encoder counting edges);
    ``round``: count n means |theta - n*res| <= res/2.
    """

    resolution: float
    quantiser: Quantiser = "floor"

    def __post_init__(self) -> None:
        if not (self.resolution > 0.0 and math.isfinite(self.resolution)):
            raise ValueError(f"encoder resolution must be > 0 rad, got {self.resolution!r}")
        if self.quantiser not in ("floor", "round"):
            raise ValueError(f"encoder_quantiser must be floor or round, got {self.quantiser!r}")

    @property
    def centre_offset(self) -> float:
        """Cell centre minus the reported value (rad)."""
        return 0.5 * self.resolution if self.quantiser == "floor" else 0.0


def _lead(lead: float) -> float:
    lead = float(lead)
    if not (0.0 <= lead <= 1.0):
        raise ValueError(f"foh_lead must be in [0, 1] (fraction of the period), got {lead!r}")
    return lead


class EdgeTimingSensing:
    """Angle from the times of encoder count transitions (a "T-method" estimator).

    A count change says the angle crossed a known boundary during the last period.  Through
    three crossings (time, boundary) - the latest and two earlier ones at least ``spacing``
    periods apart - a parabola (constant acceleration) gives the angle between transitions,
    kept inside the count cell at each sample instant (the only thing the encoder guarantees;
    a fit that would leave the cell without a count change is reflected back: it turned).  The parabola
    also predicts each new crossing's time, clipped into the period in which the count
    changed (its midpoint while fewer than two crossings are known), so at constant speed or
    acceleration the crossing times, and hence the estimate, become exact.  The spacing keeps
    the half-period uncertainty of a crossing time small against the fit's baseline when
    counts change every period.  A turning point shows as the same boundary crossed back, or
    as the curvature of decelerating crossings, and the parabola turns with it.
    """

    name = "edge"

    HISTORY = 64                          # crossings kept for choosing the fit points

    def __init__(self, period: float, encoder: EncoderModel, lead: float = 0.5,
                 spacing: float = 16.0) -> None:
        self.period = float(period)
        self.encoder = encoder
        self.lead = _lead(lead)
        spacing = float(spacing)
        if not (spacing >= 0.0 and math.isfinite(spacing)):
            raise ValueError(f"edge_spacing must be >= 0 periods, got {spacing!r}")
        self.spacing = spacing
        self._min_gap = spacing * self.period
        self._res = encoder.resolution
        self._inv_res = 1.0 / encoder.resolution
        # boundary between the cells reported as a and a + res
        self._edge = encoder.resolution if encoder.quantiser == "floor" else 0.5 * encoder.resolution
        self._lo_off = 0.0 if encoder.quantiser == "floor" else -0.5 * encoder.resolution
        self.reset(0.0)
        self._primed = False

    def reset(self, angle: float, reference: float = 0.0) -> None:
        """At rest in the cell reported as ``angle``: no crossing seen yet."""
        self._x = float(angle)
        self._t = 0.0                     # time of the latest sample (s, own clock)
        self._tb = [0.0] * self.HISTORY   # crossing times, ring buffer
        self._bb = [0.0] * self.HISTORY   # their boundaries
        self._events = 0
        self._t2 = self._b2 = 0.0         # the latest crossing
        self._v = 0.0                     # model at the latest crossing: velocity,
        self._a = 0.0                     # acceleration
        self._p = self._x + self._lo_off + 0.5 * self._res   # estimate at the sample instant
        self._s = 0.0                     # and its slope
        self._primed = True

    def _model(self, t: float) -> float:
        """The fitted motion at time ``t`` (not bound to the cell)."""
        dt = t - self._t2
        return self._b2 + dt * (self._v + 0.5 * self._a * dt)

    def _crossing(self, b: float, t_lo: float, t_hi: float, frac: float) -> None:
        """Record a crossing of boundary ``b`` somewhere in (t_lo, t_hi]."""
        tc = t_lo + frac * (t_hi - t_lo)
        if self._events >= 2:
            y_lo, y_hi = self._model(t_lo), self._model(t_hi)
            if y_hi != y_lo:                       # secant root of the model, clipped
                tc = t_lo + (b - y_lo) / (y_hi - y_lo) * (t_hi - t_lo)
                tc = t_lo if tc < t_lo else t_hi if tc > t_hi else tc
        tb, bb, size = self._tb, self._bb, self.HISTORY
        i2 = self._events % size
        tb[i2], bb[i2] = tc, b
        self._events += 1
        self._t2, self._b2 = tc, b
        # fit points: the latest crossing, then the newest ones min_gap further back each
        gap = self._min_gap
        i1 = i0 = -1
        t_need = tc - gap
        for back in range(1, min(self._events, size)):
            j = (i2 - back) % size
            if tb[j] <= t_need and tb[j] < tc:
                if i1 < 0:
                    i1, t_need = j, tb[j] - gap
                elif tb[j] < tb[i1]:
                    i0 = j
                    break
        if i1 < 0:                                      # no second crossing yet
            self._v = self._a = 0.0
            return
        t1, b1 = tb[i1], bb[i1]
        d2 = (b - b1) / (tc - t1)
        if i0 < 0:
            self._v, self._a = d2, 0.0
            return
        t0, b0 = tb[i0], bb[i0]
        d1 = (b1 - b0) / (t1 - t0)
        self._a = 2.0 * (d2 - d1) / (tc - t0)
        self._v = d2 + 0.5 * self._a * (tc - t1)

    def update(self, angle: float, reference: float = 0.0) -> float:
        x = float(angle)
        if not self._primed:
            self.reset(x)
        t_prev = self._t
        t = t_prev + self.period
        self._t = t
        if x != self._x:
            m = round((x - self._x) * self._inv_res)
            n = abs(m)
            step = self._res if m > 0 else -self._res
            a = self._x
            for j in range(n):                           # each boundary crossed, in order
                lower = a if step > 0.0 else a + step
                self._crossing(lower + self._edge, t_prev, t, (j + 0.5) / n)
                a += step
            self._x = x
        self._at_sample()
        return self._p + self._s * (self.lead * self.period)

    def _at_sample(self) -> None:
        """Angle and slope at the sample instant, consistent with the count cell there."""
        lo = self._x + self._lo_off
        mid = lo + 0.5 * self._res
        if self._events == 0:
            self._p, self._s = mid, 0.0
            return
        dt = self._t - self._t2
        est, slope = self._b2 + dt * (self._v + 0.5 * self._a * dt), self._v + self._a * dt
        hi = lo + self._res
        if lo <= est <= hi:
            self._p, self._s = est, slope
            return
        # the fit says it should have left the cell, but no count came: it turned inside.
        # Reflect the overshoot back from the edge (reversing the slope), no further than the centre.
        r = 2.0 * hi - est if est > hi else 2.0 * lo - est
        if (est > hi and r > mid) or (est < lo and r < mid):
            self._p, self._s = r, -slope
        else:
            self._p, self._s = mid, 0.0

    def reconstruct(self, tau: float) -> float:
        """Estimate ``tau`` after the latest sample: the sample-instant estimate moved on by its slope.

        Only the sample instant is bound to the count cell; in between the angle may leave it.
        """
        return self._p + self._s * tau


@dataclass(frozen=True)
class KalmanConfig:
    """Noise model of the ``kalman`` scheme.

    ``input_noise_v``: white voltage noise per sample standing for unmodelled torque (cogging,
    friction ripple, amplifier error).  ``disturbance_rate_v``: how fast (V per sqrt(s)) the
    slowly varying input disturbance (Coulomb friction, parameter error times V_d) may drift.
    """

    input_noise_v: float = 0.1
    disturbance_rate_v: float = 1.0

    def validate(self) -> None:
        if not (self.input_noise_v > 0.0 and math.isfinite(self.input_noise_v)):
            raise ValueError(f"kalman_input_noise_v must be > 0, got {self.input_noise_v!r}")
        if not (self.disturbance_rate_v >= 0.0 and math.isfinite(self.disturbance_rate_v)):
            raise ValueError(f"kalman_disturbance_rate_v must be >= 0, got {self.disturbance_rate_v!r}")


def _zoh_model(params: PendulumParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, Gamma) of eq. 8 under a held voltage for ``dt`` (exact, by the block exponential)."""
    A, B = (np.array(m, dtype=float) for m in params.matrices())
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = A, B
    E = scipy.linalg.expm(M * dt)
    return E[:2, :2], E[:2, 2]


class KalmanSensing:
    """Steady-state Kalman filter on x = (theta, omega, d): plant of eq. 8 with input V + d.

    Each tick: ``update(sample)`` corrects the prediction with the count cell centre and returns
    the angle predicted ``lead`` of a period ahead; ``velocity`` is the matching velocity;
    ``command(v)`` then propagates the state over the period with the voltage sent.
    """

    name = "kalman"

    def __init__(self, period: float, params: PendulumParams, encoder: EncoderModel,
                 cfg: KalmanConfig = KalmanConfig(), lead: float = 0.5) -> None:
        cfg.validate()
        self.period = float(period)
        self.encoder, self.cfg, self.lead = encoder, cfg, _lead(lead)
        phi2, gam2 = _zoh_model(params, self.period)
        phi = np.zeros((3, 3))
        phi[:2, :2], phi[:2, 2], phi[2, 2] = phi2, gam2, 1.0     # d acts like the input voltage
        gam = np.array([gam2[0], gam2[1], 0.0])
        c = np.array([[1.0, 0.0, 0.0]])
        q = cfg.input_noise_v ** 2 * np.outer(gam, gam)
        q[2, 2] += cfg.disturbance_rate_v ** 2 * self.period
        q += 1e-18 * np.eye(3)                                  # keep the Riccati equation definite
        r = np.array([[encoder.resolution ** 2 / 12.0]])         # uniform quantisation noise
        p = scipy.linalg.solve_discrete_are(phi.T, c.T, q, r)   # prior covariance
        self.gain = (p @ c.T / (c @ p @ c.T + r).item()).ravel()  # measurement update x += L*(y - theta)
        self.phi, self.gam = phi, gam
        ph, gh = _zoh_model(params, self.lead * self.period)     # to the output instant
        self._out = (float(ph[0, 0]), float(ph[0, 1]), float(gh[0]), float(ph[1, 0]), float(ph[1, 1]),
                     float(gh[1]))
        self._phi = tuple(float(v) for v in phi.ravel())
        self._gam = tuple(float(v) for v in gam)
        self._l = tuple(float(v) for v in self.gain)
        self._c0 = encoder.centre_offset
        self.velocity = 0.0
        self.reset(0.0)
        self._primed = False

    def reset(self, angle: float, reference: float = 0.0, velocity: float = 0.0) -> None:
        self._th, self._om, self._d = float(angle) + self._c0, float(velocity), 0.0
        self._u = 0.0
        self.velocity = float(velocity)
        self._primed = True

    def update(self, angle: float, reference: float = 0.0) -> float:
        if not self._primed:
            self.reset(angle)
        innov = float(angle) + self._c0 - self._th
        l0, l1, l2 = self._l
        th, om, d = self._th + l0 * innov, self._om + l1 * innov, self._d + l2 * innov
        self._th, self._om, self._d = th, om, d
        p11, p12, g1, p21, p22, g2 = self._out
        u = self._u + d                                  # last voltage as the guess for this hold
        self.velocity = p21 * th + p22 * om + g2 * u
        return p11 * th + p12 * om + g1 * u

    def reconstruct(self, tau: float) -> float:
        """Angle ``tau`` after the latest sample, to first order (acceleration term ~ 1e-6 rad / T^2)."""
        return self._th + self._om * tau

    def command(self, voltage: float) -> None:
        """The voltage sent this tick: propagate the estimate to the next sample."""
        u = float(voltage)
        self._u = u
        f = self._phi
        g0, g1, _ = self._gam
        th, om, d = self._th, self._om, self._d
        self._th = f[0] * th + f[1] * om + f[2] * d + g0 * u
        self._om = f[3] * th + f[4] * om + f[5] * d + g1 * u
        self._d = d
