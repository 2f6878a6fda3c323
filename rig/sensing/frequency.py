"""The holds' frequency response (the paper's Fig. 3), *measured* by running the real hold objects;
the closed form is kept only as a cross-check (rig/study/fig3.py)."""
from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from rig.sensing.blocks import FirstOrderHold, ZeroOrderHold, check_period

__all__ = ["hold_frequency_response", "hold_frequency_response_analytic"]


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
    x = 2.0 * math.pi * float(f_hz) * check_period(period)
    if x == 0.0:
        return 1.0 + 0.0j
    zoh = (1.0 - complex(math.cos(x), -math.sin(x))) / complex(0.0, x)
    return zoh if kind == "zoh" else complex(1.0, x) * zoh * zoh
