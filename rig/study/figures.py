"""The study's PNGs (matplotlib's Agg canvas, no pyplot state; fixed layouts).

Every axis is labelled with its unit; the reference frequency is marked where it matters.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from rig.analysis.spectrum import SpectrumComparison
from rig.output import OutputTarget, write_file
from rig.study import fig3 as fig3_mod

DPI = 100


def _save(fig, path: Path, target: OutputTarget | None) -> None:
    """A PNG by rig.output's rule (temporary file, renamed when complete; --force as the target says)."""
    t = target or OutputTarget("--out")
    with write_file(path, t.flag, t.force, t.inputs) as f:
        fig.savefig(f, format="png")


def _figure(width: float, height: float):
    from rig.analysis.plot_canvas import new_figure
    return new_figure(width, height, DPI)


def fig3_png(path: Path, period: float, points: list[fig3_mod.HoldPoint], f_ref: float = 2.0,
             target: OutputTarget | None = None):
    """Magnitude, phase and |phase| of ZOH and FOH against frequency (log axis from 0.5 Hz to
    Nyquist, so the reference frequency is visible), the measured points and the value at f_ref."""
    f, resp = fig3_mod.curves(period)
    fig = _figure(7.5, 9.5)
    fig.subplots_adjust(left=0.13, right=0.97, top=0.92, bottom=0.06, hspace=0.42)
    ax = [fig.add_subplot(3, 1, i + 1) for i in range(3)]
    styles = {"zoh": ("tab:blue", "ZOH"), "foh": ("tab:red", "FOH (causal, extrapolating)")}
    for kind, h in resp.items():
        color, label = styles[kind]
        ax[0].plot(f, np.abs(h), color=color, label=label)
        ax[1].plot(f, np.angle(h), color=color, label=label)
        ax[2].plot(f, np.abs(np.angle(h)), color=color, label=label)
        pts = [p for p in points if p.kind == kind]
        ax[0].plot([p.f_hz for p in pts], [p.magnitude for p in pts], "o", color=color, ms=4)
        ax[1].plot([p.f_hz for p in pts], [p.phase for p in pts], "o", color=color, ms=4)
        ax[2].plot([p.f_hz for p in pts], [abs(p.phase) for p in pts], "o", color=color, ms=4)
        at = next((p for p in pts if p.f_hz == f_ref), None)
        if at is not None:          # the reference point: a ring and its measured value
            for a, y in ((ax[0], at.magnitude), (ax[1], at.phase), (ax[2], abs(at.phase))):
                a.plot([f_ref], [y], "o", ms=11, mfc="none", mec=color, mew=1.5)
            # the values in the panel's top-left corner, above both curves (they rise with frequency
            # from their smallest value at the left edge), so no curve runs through its own label
            row = 0 if kind == "zoh" else 1
            ax[2].text(0.02, 0.96 - 0.09 * row, f"{label.split()[0]} at {f_ref:g} Hz (ring): |H| = {at.magnitude:.6f}, "
                       f"phase = {at.phase:.3g} rad", transform=ax[2].transAxes, ha="left", va="top", fontsize=8,
                       color=color, gid=f"label_{kind}")
    ny = 0.5 / period
    for a in ax:
        a.set_xscale("log")
        a.set_xlim(0.5, ny)
        a.axvline(f_ref, color="grey", lw=0.8, ls=":")
        a.set_xlabel("frequency (Hz), log scale")
        a.grid(True, which="both", alpha=0.3)
    ax[2].set_yscale("log")
    ax[0].text(f_ref * 1.08, 1.5, f"{f_ref:g} Hz reference", color="grey", fontsize=8)
    ax[0].set_ylabel("magnitude |H| (1 = unity)")
    ax[1].set_ylabel("phase (rad)")
    ax[2].set_ylabel("|phase| (rad), log scale")
    ax[0].legend(loc="lower left", fontsize=9)
    fig.suptitle(f"Fig. 3: ZOH and FOH hold response, T = {period * 1e3:g} ms (Nyquist {ny:g} Hz)\n"
                 "lines: closed form; dots: measured on rig.sensing's holds; rings: the reference frequency",
                 fontsize=10)
    ax[2].set_ylim(top=ax[2].get_ylim()[1] * 300)   # head room on the log axis for the two labels
    _save(fig, path, target)
    return fig


def fig8_png(path: Path, comparisons: dict[str, SpectrumComparison], reference: str, title: str,
             f_max: float = 20.0, target: OutputTarget | None = None):
    """Error spectra normalised to the reference scheme's largest component (percent)."""
    fig = _figure(8.5, 4.2)
    fig.subplots_adjust(left=0.09, right=0.72, top=0.86, bottom=0.12)
    ax = fig.add_subplot(1, 1, 1)
    first = next(iter(comparisons.values()))
    m = first.freqs <= f_max
    ax.plot(first.freqs[m], first.reference_percent[m], color="0.6", lw=1.0, label=reference.upper())
    for name, comp in comparisons.items():
        ax.plot(comp.freqs[m], comp.percent[m], lw=2.0 if name == "foh" else 1.2,
                label=f"{name.upper()}: {-comp.suppression * 100:+.0f} %")
    ax.axvline(first.f_hz, color="grey", lw=0.6, ls=":", zorder=0)
    ax.set_xlim(0, f_max)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel(f"|E(f)|, % of the {reference.upper()} spectrum's maximum")
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False,
              title=f"{first.f_hz:g} Hz component\nvs {reference.upper()}", title_fontsize=8)
    _save(fig, path, target)
    return fig
