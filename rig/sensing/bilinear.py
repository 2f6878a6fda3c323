"""The bilinear (Tustin) map of an analogue filter, with the arithmetic of ``scipy.signal.bilinear``
(scipy 1.17) and its ``normalize``, for the 1-D case.

Why a copy: importing ``scipy.signal`` costs ~0.8 s (it pulls in ``scipy.stats``), which every
``rig run``, every sweep worker and every study process paid for two first/second-order designs;
and a logged session's ``replay --rerun`` must reproduce the designed coefficients bit for bit
whatever scipy release the user has installed (scipy has changed this function's arithmetic
between releases). The numpy operations here are scipy 1.17's, in its order, so the floats
are the same (tests/test_bilinear.py: exact against recorded values and against scipy).
"""
from __future__ import annotations

import warnings
from typing import Sequence

import numpy as np


class BadCoefficients(UserWarning):
    """The numerator's leading coefficients are ~0 after normalisation (as scipy warns)."""


def bilinear(b: Sequence[float], a: Sequence[float], fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Digital (b, a) of the analogue b(s)/a(s) under s = 2 fs (z - 1)/(z + 1); a[0] = 1."""
    fs = float(fs)
    if not (fs > 0.0 and np.isfinite(fs)):
        raise ValueError(f"bilinear: fs must be a positive finite frequency, got {fs!r}")
    b_arr = np.trim_zeros(np.atleast_1d(np.asarray(b, dtype=float)), "f")
    a_arr = np.trim_zeros(np.atleast_1d(np.asarray(a, dtype=float)), "f")
    if b_arr.ndim != 1 or a_arr.ndim != 1 or not a_arr.size or not b_arr.size:
        raise ValueError("bilinear: b and a must be 1-D coefficient lists, neither all zero")
    # fs*2 split between the two factors, as scipy does, against overflow for large fs and order
    fac = np.sqrt(fs * 2)
    poly = np.polynomial.Polynomial
    zp1 = poly((+1, 1)) / fac           # (z + 1) / fac, coefficients lowest power first
    zm1 = poly((-1, 1)) * fac           # (z - 1) * fac
    n = max(len(a_arr), len(b_arr)) - 1
    numerator = sum(b_ * zp1 ** (n - q) * zm1 ** q for q, b_ in enumerate(b_arr[::-1]))
    denominator = sum(a_ * zp1 ** (n - p) * zm1 ** p for p, a_ in enumerate(a_arr[::-1]))
    return _normalize(numerator.coef[::-1].copy(), denominator.coef[::-1].copy())


def _normalize(num: np.ndarray, den: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """scipy.signal.normalize for one numerator: a[0] = 1, leading ~0 numerator terms dropped."""
    nz = np.flatnonzero(den)
    if not nz.size:
        raise ValueError("bilinear: the denominator is zero")
    den = den[nz[0]:]
    num, den = num / den[0], den / den[0]
    lead = 0
    while lead < num.size and abs(num[lead]) <= 1e-14:
        lead += 1
    if lead:
        warnings.warn("Badly conditioned filter coefficients (numerator): the results may be meaningless",
                      BadCoefficients, stacklevel=3)
        num = num[min(lead, num.size - 1):]
    return num, den
