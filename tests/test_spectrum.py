"""rig.analysis.spectrum: the Fig. 8 DFT of a steady-state error."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rig.analysis.spectrum import compare_spectra, error_spectrum

T = 1e-3
N = 4000                     # 8 whole cycles of 2 Hz
t = np.arange(N) * T


def test_sine_amplitude_and_bin() -> None:
    e = 0.003 * np.sin(2 * math.pi * 2.0 * t + 0.4) + 0.001 * np.sin(2 * math.pi * 6.0 * t) + 0.02
    s = error_spectrum(e, T)
    assert s.freqs[1] == pytest.approx(1 / (N * T))
    assert s.at(2.0) == pytest.approx(0.003, rel=1e-9)
    assert s.at(6.0) == pytest.approx(0.001, rel=1e-9)
    assert s.amplitude[0] == 0.0                  # the mean is removed
    assert s.at(4.0) < 1e-15                      # whole cycles: no leakage


def test_suppression_and_normalisation() -> None:
    ref = 0.004 * np.sin(2 * math.pi * 2.0 * t) + 0.001 * np.sin(2 * math.pi * 10.0 * t)
    foh = 0.0024 * np.sin(2 * math.pi * 2.0 * t) + 0.001 * np.sin(2 * math.pi * 10.0 * t)
    c = compare_spectra(foh, ref, T, 2.0)
    assert c.suppression == pytest.approx(0.4, rel=1e-9)
    assert c.reference_percent.max() == pytest.approx(100.0)
    k2 = int(np.argmin(np.abs(c.freqs - 2.0)))
    assert c.percent[k2] == pytest.approx(60.0, rel=1e-9)
    k10 = int(np.argmin(np.abs(c.freqs - 10.0)))
    assert c.percent[k10] == pytest.approx(c.reference_percent[k10]) == pytest.approx(25.0)


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="NaN"):
        error_spectrum(np.array([0.0, np.nan, 1.0]), T)
    with pytest.raises(ValueError, match="same length"):
        compare_spectra(np.ones(10) * np.arange(10), np.arange(12.0), T, 2.0)
    with pytest.raises(ValueError, match="non-constant"):
        compare_spectra(np.arange(10.0), np.ones(10), T, 2.0)


def test_nyquist_bin_is_not_doubled() -> None:
    """A cosine of amplitude a at Nyquist, a·(−1)^n, has no mirror image: its one-sided amplitude is a."""
    n = np.arange(N)
    a = 0.0025
    e = a * np.cos(math.pi * n) + 0.003 * np.sin(2 * math.pi * 2.0 * t)
    s = error_spectrum(e, T)
    assert s.freqs[-1] == pytest.approx(0.5 / T)
    direct = abs(np.sum(e * (-1.0) ** n)) / N          # the DFT sum at N/2, written out
    assert s.amplitude[-1] == pytest.approx(direct, rel=1e-9)
    assert s.amplitude[-1] == pytest.approx(a, rel=1e-9)
    assert s.at(2.0) == pytest.approx(0.003, rel=1e-9)


def test_odd_length_last_bin_is_doubled() -> None:
    """Odd N: the last bin, (N−1)/2, is below Nyquist and has a mirror, so a cosine there reads a too."""
    m = N + 1
    k = (m - 1) // 2
    n = np.arange(m)
    s = error_spectrum(0.002 * np.cos(2 * math.pi * k * n / m), T)
    assert s.amplitude[-1] == pytest.approx(0.002, rel=1e-9)
