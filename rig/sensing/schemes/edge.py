"""``edge``: count-transition timing (beyond the paper).

A count change says the true angle crossed a known cell boundary during the last period; a
least-squares parabola through the recent crossings gives a sub-count angle estimate between
transitions, kept inside the current count cell at the sample instants.  Needs only the
encoder's resolution and quantiser convention, no plant model.  It outputs its estimate
``lead`` of a period after the sample (the centre of the hold interval over which the command
acts), like the FOH.  Per-tick work is plain floats.
"""
from __future__ import annotations

import math
from bisect import bisect_left as _bisect_left

from ..base import Scheme, SchemeInputs
from ..encoder import EncoderModel, check_lead

__all__ = ["EdgeTimingSensing", "SCHEMES"]


def _det3(m: tuple[tuple[float, float, float], ...]) -> float:
    return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))


class EdgeTimingSensing:
    """Angle from the times of encoder count transitions (a "T-method" estimator).

    A count change says the angle crossed a known boundary during the last period; its time
    is taken as the middle of that period (uniform +-T/2 error; crossings in one period are
    spread evenly over it).  A least-squares parabola (constant acceleration) through the
    crossings of the last ``window`` periods - at least the last three - averages those time
    errors and gives the angle between transitions.  At each sample instant the estimate is
    kept inside the count cell (the only thing the encoder guarantees).  A fit that has left
    the cell without a count change holds the edge while within half a count of it (fit
    noise); further out the motion must have turned inside the cell, and the estimate comes
    back from the edge as far as the cell centre.
    """

    name = "edge"
    HISTORY = 64                          # crossings kept

    def __init__(self, period: float, encoder: EncoderModel, lead: float = 0.5,
                 window: float = 20.0) -> None:
        self.period = float(period)
        self.encoder = encoder
        self.lead = check_lead(lead)
        window = float(window)
        if not (window >= 0.0 and math.isfinite(window)):
            raise ValueError(f"edge_window must be >= 0 periods, got {window!r}")
        self.window = window
        self._span = window * self.period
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
        # crossing times and their boundaries, a ring buffer stored twice over (entry i also at
        # i + HISTORY), so the newest HISTORY entries are always one contiguous, ascending run
        self._tb = [0.0] * (2 * self.HISTORY)
        self._bb = [0.0] * (2 * self.HISTORY)
        self._events = 0
        self._t2 = self._b2 = 0.0         # the fit is written about the latest crossing time:
        self._c0 = self._v = self._a = 0.0   # theta(t) = c0 + v dt + a dt^2 / 2, dt = t - t2
        self._p = self._x + self._lo_off + 0.5 * self._res   # estimate at the sample instant
        self._s = 0.0                     # and its slope
        self._primed = True

    def _fit(self) -> None:
        """Least-squares parabola (or line, or point) through the recent crossings."""
        tb, bb, size = self._tb, self._bb, self.HISTORY
        n_all = min(self._events, size)
        top = (self._events - 1) % size + size + 1      # one past the newest entry's doubled index
        t2 = tb[top - 1]
        self._t2 = t2
        # the crossings in the window, at least the last three: crossing times never decrease,
        # so those at or after the window's start are the newest ones, found by bisection
        n = top - _bisect_left(tb, t2 - self._span, top - n_all, top)
        if n < 3:
            n = 3 if n_all >= 3 else n_all
        # normal equations in plain floats (no allocation on the 1 kHz path), u = dt^2 / 2,
        # summed newest first
        s1 = s2 = s3 = s4 = sy = syd = syu = 0.0
        for j in range(top - 1, top - 1 - n, -1):
            d = tb[j] - t2
            y = bb[j]
            d2 = d * d
            s1 += d
            s2 += d2
            s3 += d2 * d
            s4 += d2 * d2
            sy += y
            syd += y * d
            syu += y * d2
        if n == 1:
            self._c0, self._v, self._a = bb[top - 1], 0.0, 0.0
            return
        if n == 2:
            det = n * s2 - s1 * s1
            self._v = (n * syd - s1 * sy) / det
            self._c0 = (sy - self._v * s1) / n
            self._a = 0.0
            return
        # [[n, s1, s2/2], [s1, s2, s3/2], [s2/2, s3/2, s4/4]] (c0, v, a) = (sy, syd, syu/2), by Cramer's
        # rule: the four 3x3 determinants (as _det3 forms them) written out, their shared 2x2 minors computed once
        # (the same products in the same order, so the same floats)
        fn, h2, h3, q4 = float(n), 0.5 * s2, 0.5 * s3, 0.25 * s4
        r0, r1, r2 = sy, syd, 0.5 * syu
        m_a = s2 * q4 - h3 * h3
        m_b = s1 * q4 - h3 * h2
        m_c = s1 * h3 - s2 * h2
        m_d = r1 * q4 - h3 * r2
        m_e = s1 * r2 - r1 * h2
        det = fn * m_a - s1 * m_b + h2 * m_c
        if det == 0.0 or not math.isfinite(det):
            self._c0, self._v, self._a = bb[top - 1], 0.0, 0.0
            return
        self._c0 = (r0 * m_a - s1 * m_d + h2 * (r1 * h3 - s2 * r2)) / det
        self._v = (fn * m_d - r0 * m_b + h2 * m_e) / det
        self._a = (fn * (s2 * r2 - r1 * h3) - s1 * m_e + r0 * m_c) / det

    def update(self, angle: float, reference: float = 0.0) -> float:
        x = float(angle)
        if not self._primed:
            self.reset(x)
        t_prev = self._t
        t = t_prev + self.period
        self._t = t
        res = self._res
        m = round((x - self._x) * self._inv_res)
        if m:
            n = abs(m)
            step = res if m > 0 else -res
            a = self._x
            tb, bb, size, period, edge = self._tb, self._bb, self.HISTORY, self.period, self._edge
            events = self._events
            for j in range(n):                           # each boundary crossed, in order
                lower = a if step > 0.0 else a + step
                i = events % size
                tb[i] = tb[i + size] = t_prev + (j + 0.5) / n * period
                bb[i] = bb[i + size] = lower + edge
                events += 1
                a += step
            self._events = events
            self._fit()
        self._x = x
        # the angle and slope at the sample instant, consistent with the count cell there
        lo = x + self._lo_off
        mid = lo + 0.5 * res
        if self._events == 0:
            self._p, self._s = mid, 0.0
        else:
            dt = t - self._t2
            est, slope = self._c0 + dt * (self._v + 0.5 * self._a * dt), self._v + self._a * dt
            hi = lo + res
            if lo <= est <= hi:
                self._p, self._s = est, slope
            else:
                # The fit has left the cell but no count came.  Up to half a count beyond the edge
                # that is fit noise: hold the edge, keep the slope.  Further out it is evidence that
                # the motion turned inside the cell: come back from the edge, no further than the centre.
                over = est - hi if est > hi else lo - est
                half = 0.5 * res
                edge, inward = (hi, -1.0) if est > hi else (lo, 1.0)
                if over <= half:
                    self._p, self._s = edge, slope
                elif over < res:
                    self._p, self._s = edge + inward * (over - half), -slope
                else:
                    self._p, self._s = mid, 0.0
        return self._p + self._s * (self.lead * self.period)

    def reconstruct(self, tau: float) -> float:
        """Estimate ``tau`` after the latest sample: the sample-instant estimate moved on by its slope.

        Only the sample instant is bound to the count cell; in between the angle may leave it.
        """
        return self._p + self._s * tau


def _build(x: SchemeInputs) -> EdgeTimingSensing:
    cfg = x.config
    return EdgeTimingSensing(x.period, EncoderModel(float(x.resolution), cfg.encoder_quantiser),
                             cfg.foh_lead, cfg.edge_window)


SCHEMES = (Scheme("edge", _build, order=50, needs=("resolution",),
                  fields=("foh_lead", "edge_window", "encoder_quantiser", "velocity_cutoff_hz", "velocity_source"),
                  summary="count-transition timing: a parabola through the recent count crossings"),)
