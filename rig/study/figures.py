"""The study's PNGs (matplotlib, headless Agg backend)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..spectrum import SpectrumComparison
from . import fig3 as fig3_mod


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def fig3_png(path: Path, period: float, points: list[fig3_mod.HoldPoint]) -> None:
    """Magnitude and phase of ZOH and FOH up to Nyquist, and |phase| on log axes."""
    plt = _pyplot()
    f, resp = fig3_mod.curves(period)
    fig, ax = plt.subplots(3, 1, figsize=(7.0, 8.5))
    styles = {"zoh": ("tab:blue", "ZOH"), "foh": ("tab:red", "FOH (causal, extrapolating)")}
    for kind, h in resp.items():
        color, label = styles[kind]
        ax[0].plot(f, np.abs(h), color=color, label=label)
        ax[1].plot(f, np.angle(h), color=color, label=label)
        ax[2].loglog(f, np.abs(np.angle(h)), color=color, label=label)
        pts = [p for p in points if p.kind == kind]
        ax[0].plot([p.f_hz for p in pts], [p.magnitude for p in pts], "o", color=color, ms=4)
        ax[1].plot([p.f_hz for p in pts], [p.phase for p in pts], "o", color=color, ms=4)
        ax[2].loglog([p.f_hz for p in pts], [abs(p.phase) for p in pts], "o", color=color, ms=4)
    ax[0].set_ylabel("magnitude")
    ax[1].set_ylabel("phase (rad)")
    ax[2].set_ylabel("|phase| (rad)")
    ax[2].set_xlabel("frequency (Hz)")
    ax[2].axvline(2.0, color="grey", lw=0.8, ls=":")
    ax[2].text(2.2, 1e-6, "2 Hz", color="grey")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
    ax[0].legend()
    ax[0].set_title(f"Fig. 3: ZOH and FOH, T = {period * 1e3:g} ms\n(lines: closed form; dots: measured "
                    "on rig.sensing's holds)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig8_png(path: Path, comparisons: dict[str, SpectrumComparison], reference: str, f_max: float = 20.0) -> None:
    """Error spectra normalised to the reference scheme's largest component (percent)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    first = next(iter(comparisons.values()))
    m = first.freqs <= f_max
    ax.plot(first.freqs[m], first.reference_percent[m], color="0.6", lw=1.0, label=reference.upper())
    for name, comp in comparisons.items():
        ax.plot(comp.freqs[m], comp.percent[m], lw=2.0 if name == "foh" else 1.2,
                label=f"{name.upper()} ({comp.f_hz:g} Hz: -{comp.suppression * 100:.0f} %)")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel(f"|E(f)| / max |E_{reference.upper()}| (%)")
    ax.set_title("Fig. 8: DFT of the steady-state closed-loop error (vs true angle)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
