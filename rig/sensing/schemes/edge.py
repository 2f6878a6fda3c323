"""``edge``: count-transition timing (beyond the paper).

A count change says the true angle crossed a known cell boundary during the last period; a
least-squares parabola through the recent crossings gives a sub-count angle estimate between
transitions, kept inside the current count cell at the sample instants.  Needs only the
encoder's resolution and quantiser convention, no plant model.  It outputs its estimate
``lead`` of a period after the sample (the centre of the hold interval over which the command
acts), like the FOH.  Per-tick work is plain floats; the fit is memoised (:func:`_parabola` is
a pure function of the window's crossings, looked up by their exact bytes).
"""
from __future__ import annotations

import math
from array import array
from bisect import bisect_left as _bisect_left
from collections import OrderedDict
from dataclasses import dataclass
from typing import Annotated

from pydantic import Field

from rig.sensing.base import Scheme, SchemeInputs
from rig.sensing.blocks import check_period
from rig.sensing.encoder import EncoderModel, check_lead

__all__ = ["EdgeOptions", "EdgeTimingSensing", "SCHEMES"]

Window = Annotated[float, Field(ge=0, le=1000)]        # periods


@dataclass(frozen=True)
class EdgeOptions:
    """The ``edge`` scheme's options (control.yaml ``sensing.options.edge``): ``window``, how far
    back (periods) the fit takes count crossings."""

    window: Window = 20.0

_HISTORY = 64                 # crossings kept
_BUFFER = 4 * _HISTORY        # crossing buffers cut back to the newest _HISTORY past this length
_MEMO_LIMIT = 4096            # memoised fits kept (about 0.5 kB each); past it the oldest goes, one per new fit


def _parabola(tb: list[float], bb: list[float], top: int, n: int, t2: float) -> tuple[float, float, float, float]:
    """(c0, v, a, a/2) of the least-squares parabola through the ``n`` (>= 3) crossings ending
    before ``top``: times ``tb``, boundaries ``bb``, written about ``t2``.

    Uses only ``n``, ``d = tb[j] - t2`` and ``y = bb[j]``, in this order (the floats of every
    session recorded so far depend on it).
    """
    # normal equations in plain floats, u = dt^2 / 2, summed newest first.  The newest crossing
    # is t2 itself: its d = t2 - t2 = +0.0 (t2 is finite), so it adds 0.0 + 0.0 = +0.0 to the
    # sums in d alone, y to sy and y * (+0.0) to syd and syu, written out here
    y = bb[top - 1]
    s1 = s2 = s3 = s4 = 0.0
    sy = 0.0 + y
    syd = syu = 0.0 + y * 0.0
    for j in range(top - 2, top - 1 - n, -1):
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
    # [[n, s1, s2/2], [s1, s2, s3/2], [s2/2, s3/2, s4/4]] (c0, v, a) = (sy, syd, syu/2), by Cramer's
    # rule: the four 3x3 determinants (as the cofactor expansion along the first row forms them) written out, their shared 2x2 minors computed once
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
        return bb[top - 1], 0.0, 0.0, 0.0
    a = (fn * (s2 * r2 - r1 * h3) - s1 * m_e + r0 * m_c) / det
    return ((r0 * m_a - s1 * m_d + h2 * (r1 * h3 - s2 * r2)) / det, (fn * m_d - r0 * m_b + h2 * m_e) / det,
            a, 0.5 * a)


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

    ``period``, ``encoder``, ``lead`` and ``window`` are fixed at construction: the constant
    products of the per-tick arithmetic are folded once (the same floats).
    """

    name = "edge"

    __slots__ = ("period", "encoder", "lead", "window", "_span", "_res", "_inv_res", "_half_res",
                 "_half_period", "_lead_t", "_edge", "_lo_off", "_x", "_t", "_tb", "_bb", "_kb", "_events",
                 "_t2", "_coef", "_p", "_s", "_primed", "_memo")

    def __init__(self, period: float, encoder: EncoderModel, lead: float = 0.5,
                 window: float = 20.0) -> None:
        self.period = check_period(period)      # finite: so are all crossing times (see _parabola)
        self.encoder = encoder
        self.lead = check_lead(lead)
        window = float(window)
        if not (window >= 0.0 and math.isfinite(window)):
            raise ValueError(f"edge_window must be >= 0 periods, got {window!r}")
        self.window = window
        self._span = window * self.period
        self._res = encoder.resolution
        self._inv_res = 1.0 / encoder.resolution
        self._half_res = 0.5 * self._res
        self._half_period = 0.5 * self.period     # (j + 0.5) / n * period of a single crossing
        self._lead_t = self.lead * self.period
        # boundary between the cells reported as a and a + res
        self._edge = encoder.resolution if encoder.quantiser == "floor" else 0.5 * encoder.resolution
        self._lo_off = 0.0 if encoder.quantiser == "floor" else -0.5 * encoder.resolution
        self._memo: OrderedDict[bytes, tuple[float, float, float, float]] = OrderedDict()
        self.reset(0.0)
        self._primed = False

    def reset(self, angle: float, reference: float = 0.0) -> None:
        """At rest in the cell reported as ``angle``: no crossing seen yet."""
        self._x = float(angle)
        self._t = 0.0                     # time of the latest sample (s, own clock)
        # crossing times and their boundaries, oldest first after a 0.0 sentinel, appended to and
        # cut back to the newest HISTORY now and then; _kb the same as raw doubles, (gap to the
        # crossing before, boundary) per entry: the memo's key
        self._tb = [0.0]
        self._bb = [0.0]
        self._kb = array("d", (0.0, 0.0))
        self._events = 0
        # the fit, written about the latest crossing time t2: theta(t) = c0 + v dt + a dt^2 / 2,
        # dt = t - t2, as (c0, v, a, a / 2) (the estimate's Horner form multiplies a / 2)
        self._t2 = 0.0
        self._coef = (0.0, 0.0, 0.0, 0.0)
        self._p = self._x + self._lo_off + 0.5 * self._res   # estimate at the sample instant
        self._s = 0.0                     # and its slope
        self._primed = True

    def _record(self, t: float, y: float) -> None:
        """The next crossing: boundary ``y`` at time ``t``."""
        tb, kb = self._tb, self._kb
        kb.append(t - tb[-1])
        kb.append(y)
        tb.append(t)
        self._bb.append(y)
        self._events += 1
        if len(tb) > _BUFFER:                           # only the newest HISTORY are ever looked at
            del tb[:-_HISTORY]
            del self._bb[:-_HISTORY]
            del kb[:-2 * _HISTORY]

    def _fit(self) -> None:
        """Least-squares parabola (or line, or point) through the recent crossings.

        Memoised: :func:`_parabola` depends on the window's ``n``, ``y`` and ``d = tb[j] - t2``
        alone.  While the window spans less than a factor two in time (``2 tb[oldest] >= t2``:
        all but a run's first window), each gap between successive crossings was computed
        exactly (Sterbenz's lemma), so ``tb[j] - t2`` is, in exact arithmetic, minus the sum of
        the stored gaps after ``j``, and ``d``, its correctly rounded value, a function of those
        gaps.  The exact bytes of the gaps and boundaries then key the fit (repeating crossing
        patterns: steady speeds, periodic motion).  A miss, and any other window, computes the
        fit as it always did.
        """
        tb = self._tb
        top = len(tb)
        events = self._events
        t2 = tb[top - 1]
        self._t2 = t2
        # the crossings in the window, at least the last three: crossing times never decrease,
        # so those at or after the window's start are the newest ones, found by bisection
        n = top - _bisect_left(tb, t2 - self._span, top - (events if events < _HISTORY else _HISTORY), top)
        if n < 3:
            if events >= 3:
                n = 3
            elif events == 1:
                self._coef = (self._bb[top - 1], 0.0, 0.0, 0.0)
                return
            else:
                self._coef = self._line(top, t2)
                return
        lo = top - n
        if 2.0 * tb[lo] < t2:
            self._coef = _parabola(tb, self._bb, top, n, t2)
            return
        key = self._kb[2 * lo + 1:2 * top].tobytes()    # boundary of the oldest, then (gap, boundary) of the rest
        fit = self._memo.get(key)
        if fit is None:
            fit = _parabola(tb, self._bb, top, n, t2)
            memo = self._memo
            if len(memo) >= _MEMO_LIMIT:
                # the oldest fit out, one per miss: clearing all 4,096 at once freed ~25,000
                # objects in one tick (a latency spike for a real-clock run)
                memo.popitem(last=False)
            memo[key] = fit
        self._coef = fit

    def _line(self, top: int, t2: float) -> tuple[float, float, float, float]:
        """Least-squares line through the only two crossings seen."""
        tb, bb, n = self._tb, self._bb, 2
        s1 = s2 = sy = syd = 0.0
        for j in range(top - 1, top - 1 - n, -1):
            d = tb[j] - t2
            y = bb[j]
            s1 += d
            s2 += d * d
            sy += y
            syd += y * d
        det = n * s2 - s1 * s1
        v = (n * syd - s1 * sy) / det
        return (sy - v * s1) / n, v, 0.0, 0.0

    def update(self, angle: float, reference: float = 0.0) -> float:
        x = angle if type(angle) is float else float(angle)
        if not self._primed:
            self.reset(x)
        t_prev = self._t
        self._t = t = t_prev + self.period
        z = (x - self._x) * self._inv_res
        # round(z) (half to even) is 0 exactly for -0.5 <= z <= 0.5: most ticks skip the call
        # (a NaN or infinite z still goes to round, which refuses it as it always did)
        if not -0.5 <= z <= 0.5:
            m = round(z)
            if m == 1:                                   # one boundary crossed, upwards
                self._record(t_prev + self._half_period, self._x + self._edge)
            elif m == -1:                                # downwards (x - r is x + (-r) in IEEE 754)
                self._record(t_prev + self._half_period, (self._x - self._res) + self._edge)
            else:
                n = abs(m)
                res = self._res
                step = res if m > 0 else -res
                a = self._x
                period, edge = self.period, self._edge
                for j in range(n):                       # each boundary crossed, in order
                    lower = a if step > 0.0 else a + step
                    self._record(t_prev + (j + 0.5) / n * period, lower + edge)
                    a += step
            self._fit()
        self._x = x
        # the angle and slope at the sample instant, consistent with the count cell there
        lo = x + self._lo_off
        if not self._events:
            p, s = lo + self._half_res, 0.0
        else:
            c0, v, a, ha = self._coef
            dt = t - self._t2
            est = c0 + dt * (v + ha * dt)
            hi = lo + self._res
            if lo <= est <= hi:
                self._p = est
                self._s = s = v + a * dt
                return est + s * self._lead_t
            # The fit has left the cell but no count came.  Up to half a count beyond the edge
            # that is fit noise: hold the edge, keep the slope.  Further out it is evidence that
            # the motion turned inside the cell: come back from the edge, no further than the centre.
            slope = v + a * dt
            over = est - hi if est > hi else lo - est
            half = self._half_res
            edge, inward = (hi, -1.0) if est > hi else (lo, 1.0)
            if over <= half:
                p, s = edge, slope
            elif over < self._res:
                p, s = edge + inward * (over - half), -slope
            else:
                p, s = lo + half, 0.0
        self._p = p
        self._s = s
        return p + s * self._lead_t

    def reconstruct(self, tau: float) -> float:
        """Estimate ``tau`` after the latest sample: the sample-instant estimate moved on by its slope.

        Only the sample instant is bound to the count cell; in between the angle may leave it.
        """
        return self._p + self._s * tau


def _build(x: SchemeInputs) -> EdgeTimingSensing:
    cfg = x.config
    return EdgeTimingSensing(x.period, EncoderModel(float(x.resolution), cfg.encoder_quantiser),
                             cfg.foh_lead, cfg.edge_window)


SCHEMES = (Scheme("edge", _build, order=50, needs=("resolution",), checked_as="zoh", options=EdgeOptions,
                  fields=("foh_lead", "edge_window", "encoder_quantiser", "velocity_cutoff_hz", "velocity_source"),
                  summary="count-transition timing: a parabola through the recent count crossings"),)
