"""The memoised edge scheme gives every bit of the unmemoised one (issue 12's lockstep speed work).

A frozen copy of rig/sensing/schemes/edge.py as it was before the memo (main ecf3941) is the
oracle: random crossing sequences (hypothesis) and whole lockstep runs on both device profiles
must give the same floats, bit for bit, old against new.
"""
from __future__ import annotations

import math
import struct
from bisect import bisect_left as _bisect_left

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import rig.sensing.schemes.edge as edge_module
from rig import runner
from rig.config.load import load_config
from rig.sensing.encoder import EncoderModel, check_lead
from rig.sensing.schemes.edge import EdgeTimingSensing

COUNT = 2 * math.pi / 4000


# ---------------------------------------------------------------- the oracle (do not edit)


def _det3(m: tuple[tuple[float, float, float], ...]) -> float:
    return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))


class FrozenEdge:
    """rig/sensing/schemes/edge.py's EdgeTimingSensing as of main ecf3941, verbatim (the oracle).

    Angle from the times of encoder count transitions (a "T-method" estimator).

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


# ---------------------------------------------------------------- helpers


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


def _feed(s, angles: list[float], taus: tuple[float, ...]) -> list[bytes]:
    """Every output of ``s`` over ``angles``: update's value and reconstruct at ``taus``, as raw bits."""
    out = []
    s.reset(angles[0])
    for x in angles:
        out.append(_bits(s.update(x)))
        out.extend(_bits(s.reconstruct(tau)) for tau in taus)
    return out


@st.composite
def _motions(draw) -> tuple[list[float], float, float, float, str]:
    """A count sequence: an idle prefix (later clock binades), then a step pattern repeated (so the
    memo hits), steps of up to three counts a tick either way, optionally off the count grid."""
    period = draw(st.sampled_from([1e-3, 5e-4, 2e-3, 1.25e-3]))
    window = draw(st.sampled_from([0.0, 2.5, 5.0, 20.0, 50.0, 1000.0]))
    lead = draw(st.sampled_from([0.0, 0.5, 1.0]))
    quantiser = draw(st.sampled_from(["floor", "round"]))
    prefix = draw(st.sampled_from([0, 3, 2500, 9000]))
    pattern = draw(st.lists(st.sampled_from([0, 0, 0, 1, 1, -1, -1, 2, -2, 3, -3]), min_size=1, max_size=40))
    repeats = draw(st.integers(1, 30))
    tail = draw(st.lists(st.integers(-3, 3), max_size=40))
    jitter = draw(st.sampled_from([0.0, 0.3, 0.49]))
    start = draw(st.integers(-50, 50))
    steps = [0] * prefix + pattern * repeats + tail
    rnd = draw(st.randoms(use_true_random=False))
    c = start
    angles = [c * COUNT]
    for k in steps:
        c += k
        angles.append(c * COUNT + (rnd.uniform(-jitter, jitter) * COUNT if jitter else 0.0))
    return angles, period, window, lead, quantiser


# ---------------------------------------------------------------- properties


@settings(max_examples=150, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(_motions(), st.sampled_from([4096, 7, 1]))
def test_random_crossing_sequences_give_the_oracles_bits(motion, memo_limit: int) -> None:
    angles, period, window, lead, quantiser = motion
    saved = edge_module._MEMO_LIMIT
    edge_module._MEMO_LIMIT = memo_limit          # also a memo that evicts at every miss
    try:
        enc = EncoderModel(COUNT, quantiser)
        taus = (0.0, 0.3 * period)
        new = _feed(EdgeTimingSensing(period, enc, lead, window), angles, taus)
    finally:
        edge_module._MEMO_LIMIT = saved
    old = _feed(FrozenEdge(period, enc, lead, window), angles, taus)
    assert new == old


def test_a_periodic_motion_is_served_from_the_memo() -> None:
    """The memo must actually hit on repeating crossing patterns (else this file tests nothing of it)."""
    e = EdgeTimingSensing(1e-3, EncoderModel(COUNT), 0.5, 20.0)
    fits = []
    angles = [_floor(0.1 * math.sin(2 * math.pi * 2.0 * k * 1e-3)) for k in range(6000)]
    e.reset(angles[0])
    for x in angles:
        before = e._events
        e.update(x)
        fits.append(e._events != before)
    assert sum(fits) > 3000
    assert 0 < len(e._memo) < sum(fits) / 2       # most fits of the later periods were looked up
    assert _feed(EdgeTimingSensing(1e-3, EncoderModel(COUNT), 0.5, 20.0), angles, (0.0,)) == \
        _feed(FrozenEdge(1e-3, EncoderModel(COUNT), 0.5, 20.0), angles, (0.0,))


def _floor(theta: float) -> float:
    return math.floor(theta / COUNT) * COUNT


@pytest.mark.parametrize("period", [0.0, -1e-3, math.inf, math.nan])
def test_a_period_that_is_not_a_positive_finite_number_is_refused(period: float) -> None:
    # finite crossing times are what _parabola's written-out newest term relies on
    with pytest.raises(ValueError, match="period"):
        EdgeTimingSensing(period, EncoderModel(COUNT))


# ---------------------------------------------------------------- whole lockstep runs


RUNS = [
    ("rig_nodes", {}, {}),
    ("cia402", {}, {}),
    ("rig_nodes", {"amplitude": 0.4, "frequency": 1.0}, {"edge_window": 5.0}),
    ("rig_nodes", {"amplitude": 0.02, "frequency": 5.0}, {"edge_window": 50.0}),
    ("cia402", {"amplitude": 0.2, "frequency": 4.0}, {"edge_window": 10.0, "foh_lead": 0.25}),
]


WALL_CLOCK = {"latency", "cpu"}       # measured host times, different in every run


@pytest.mark.parametrize("hardware, trajectory, sensing", RUNS)
def test_a_lockstep_run_gives_the_oracles_tick_records(monkeypatch, hardware, trajectory, sensing) -> None:
    cfg = load_config().replace(hardware=hardware, loop={"clock": "sim", "duration": 3.0},
                                sensing={"scheme": "edge", **sensing})
    if trajectory:
        cfg = cfg.replace(trajectory=trajectory)
    new = runner.run(cfg)
    monkeypatch.setattr(edge_module, "EdgeTimingSensing", FrozenEdge)
    old = runner.run(cfg)
    assert (new.counters.ticks, new.reason) == (old.counters.ticks, old.reason) == (3000, "completed")
    a, b = new.records.as_dict(), old.records.as_dict()
    assert a.keys() == b.keys()
    for name in a.keys() - WALL_CLOCK:
        assert a[name].dtype == b[name].dtype and a[name].tobytes() == b[name].tobytes(), name
    assert np.array_equal(a["sensed"], b["sensed"])   # (and the column the scheme writes is a real one)
