"""The DFT of a steady-state tracking error (the paper's Fig. 8), as pure array functions.

Used by ``rig study`` (simulated runs) and by reports of logged sessions alike.  Give it a
window of whole reference cycles (rig.analysis.stats.steady_state_slice): then the reference
frequency sits exactly on a DFT bin and neither it nor its harmonics leak.  The mean is
removed first: a constant offset (e.g. the floor quantiser's half-count bias) is not a
tracking-error component the paper's figure is about.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ErrorSpectrum:
    freqs: np.ndarray        # Hz, 0 .. Nyquist, bin spacing 1/(N T)
    amplitude: np.ndarray    # single-sided amplitude, in the error's unit (a sine of amplitude a -> a)

    def at(self, f_hz: float) -> float:
        """Amplitude of the bin nearest ``f_hz``."""
        return float(self.amplitude[int(np.argmin(np.abs(self.freqs - f_hz)))])


def error_spectrum(error: np.ndarray, period: float) -> ErrorSpectrum:
    """Single-sided amplitude spectrum of ``error`` sampled every ``period`` s (mean removed)."""
    e = np.asarray(error, dtype=float)
    if e.ndim != 1 or len(e) < 2:
        raise ValueError("error: need a 1-D array of at least 2 samples")
    if not np.all(np.isfinite(e)):
        raise ValueError("error: contains NaN or inf (cut the window to valid samples)")
    n = len(e)
    x = np.fft.rfft(e - e.mean())
    amp = np.abs(x) * (2.0 / n)
    amp[0] = 0.0
    if n % 2 == 0:
        amp[-1] *= 0.5                      # the Nyquist bin has no mirror image
    return ErrorSpectrum(np.fft.rfftfreq(n, period), amp)


@dataclass(frozen=True)
class SpectrumComparison:
    """Two error spectra on one scale: percent of the reference spectrum's largest component."""

    freqs: np.ndarray
    percent: np.ndarray              # |E(f)| / max|E_ref| * 100
    reference_percent: np.ndarray    # |E_ref(f)| / max|E_ref| * 100
    f_hz: float                      # the component compared
    ratio: float                     # |E(f_hz)| / |E_ref(f_hz)|

    @property
    def suppression(self) -> float:
        """Fraction by which the ``f_hz`` component is smaller than the reference's (Fig. 8: ~0.4)."""
        return 1.0 - self.ratio


def compare_spectra(error: np.ndarray, reference_error: np.ndarray, period: float,
                    f_hz: float) -> SpectrumComparison:
    """Fig. 8: ``error``'s spectrum against ``reference_error``'s (e.g. FOH against ZOH)."""
    s, r = error_spectrum(error, period), error_spectrum(reference_error, period)
    if len(s.freqs) != len(r.freqs):
        raise ValueError("error and reference_error must have the same length (same window)")
    peak = float(r.amplitude.max())
    if peak <= 0.0:
        raise ValueError("reference_error: no non-constant component to normalise to")
    ref_f = r.at(f_hz)
    return SpectrumComparison(s.freqs, s.amplitude / peak * 100.0, r.amplitude / peak * 100.0, float(f_hz),
                              s.at(f_hz) / ref_f if ref_f > 0.0 else float("nan"))
