"""Table 4-style experiment reports computed from session files only.

Each session's figures come from its own logged tick rows and resolved config through
rig/stats.py (the same steady-state window and peak-to-peak measure as `rig run`'s
summary), so a report of an old session reproduces exactly. Writes report.md with a
Table 4-style table beside the paper's Table 3/4 values, a Fig. 8-style DFT of the
steady-state error (ZOH vs FOH, normalised to the ZOH maximum) and time plots.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..stats import ErrorStats, error_stats, overrun, steady_state_slice
from .reader import Session

# The paper's closed-loop peak-to-peak tracking errors, % (Table 3: simulation; Table 4: experiment)
PAPER_TABLE3 = {"zoh": 2.0286, "foh": 1.5693, "zoh+filter": 1.0755, "foh+filter": 0.9303}
PAPER_TABLE4 = {"zoh": 3.3404, "foh": 2.7345, "zoh+filter": 2.2293, "foh+filter": 2.1790}
PAPER_FIG8_SUPPRESSION = "about 40 %"

DFT_FIGURE, TIME_FIGURE = "fig8_dft.png", "time_plots.png"


@dataclass(frozen=True)
class SessionFigures:
    session: Session
    window: slice
    cycles: int
    encoder: ErrorStats | None          # e = θ_d − θ_encoder (what the lab measures)
    true: ErrorStats | None             # e = θ_d − θ_true (simulator only)
    missed_deadlines: int               # ticks whose command went out after the next tick's deadline
    lost_frames: int                    # ticks without an encoder sample

    @property
    def label(self) -> str:
        s = self.session
        return s.name if s.name == s.scheme else f"{s.name} ({s.scheme})"


def session_figures(s: Session) -> SessionFigures:
    loop, traj = s.loop, s.trajectory
    T, amp, freq = s.period, float(traj["amplitude"]), float(traj["frequency"])
    t = s.ticks["t"]
    if len(t) and not np.isfinite(t).all():     # older files: a fault's last row had no time
        t = np.where(np.isfinite(t), t, s.ticks["k"] * T)
    window = steady_state_slice(t, float(loop["settle_time"]), freq, T)
    cycles = round((window.stop - window.start) * T * freq)
    enc = error_stats(s.ticks["error"], window, amp)
    true = error_stats(s.ticks["theta_d"] - s.ticks["theta_true"], window, amp)
    # the loop's own missed-deadline rule (rig.stats.overrun), real clock only
    if s.clock == "real":
        missed = int(np.sum(overrun(s.ticks["lateness"], s.ticks["latency"], T) > 0.0))
    else:
        missed = 0
    return SessionFigures(s, window, cycles, enc, true, missed, int(np.sum(s.ticks["missed"])))


def error_spectrum(fig: SessionFigures) -> tuple[np.ndarray, np.ndarray, int]:
    """One-sided amplitude spectrum (rad) of the steady-state encoder error, its mean removed.

    The window is a whole number of reference cycles, so the reference frequency falls on a
    bin (index = cycles) and does not leak. The mean is the floor quantiser's constant
    half-count offset, not a tracking dynamic; it would otherwise be the largest "component".
    """
    e = fig.session.ticks["error"][fig.window]
    e = e[np.isfinite(e)]
    n = len(e)
    amp = np.abs(np.fft.rfft(e - e.mean())) * 2.0 / n
    freqs = np.fft.rfftfreq(n, fig.session.period)
    return freqs, amp, fig.cycles


def _fmt(x: float | None, spec: str) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _pair(figs: list[SessionFigures], a: str, b: str) -> tuple[SessionFigures, SessionFigures] | None:
    first = {}
    for f in figs:
        if f.encoder is not None and f.cycles > 0:
            first.setdefault(f.session.scheme, f)
    return (first[a], first[b]) if a in first and b in first else None


def suppression(zoh: SessionFigures, foh: SessionFigures) -> tuple[float, float, float]:
    """Reference-frequency error amplitude of each (rad) and FOH's suppression of it, %."""
    _, az, kz = error_spectrum(zoh)
    _, af, kf = error_spectrum(foh)
    a0, a1 = float(az[kz]), float(af[kf])
    return a0, a1, (1.0 - a1 / a0) * 100.0


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width, height), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def plot_dft(pairs: list[tuple[SessionFigures, SessionFigures]], path: Path) -> None:
    fig = _figure(9.0, 3.6 * len(pairs))
    for row, (zoh, foh) in enumerate(pairs):
        fz, az, kz = error_spectrum(zoh)
        ff, af, _ = error_spectrum(foh)
        norm = az[1:].max()
        freq = zoh.session.trajectory["frequency"]
        for col, (fmax, log) in enumerate(((10.0 * freq, False), (0.5 / zoh.session.period, True))):
            ax = fig.add_subplot(len(pairs), 2, 2 * row + col + 1)
            ax.plot(fz[1:], az[1:] / norm * 100, color="0.6", lw=0.6 if log else 1.0,
                    label=zoh.session.scheme.upper())
            ax.plot(ff[1:], af[1:] / norm * 100, color="k", lw=0.8 if log else 1.8,
                    label=foh.session.scheme.upper())
            ax.set_xlim(0, fmax)
            if log:
                ax.set_yscale("log")
                ax.set_xscale("log")
                ax.set_xlim(fz[1], fmax)
            ax.set_xlabel("frequency (Hz)")
            ax.set_ylabel(f"|E| / max|E {zoh.session.scheme.upper()}| (%)")
            ax.grid(True, alpha=0.3)
            ax.legend(loc="upper right", fontsize=8)
            a0, a1, sup = suppression(zoh, foh)
            ax.set_title(f"{zoh.session.scheme} vs {foh.session.scheme}: {freq:g} Hz suppressed {sup:.1f} %"
                         if not log else "full band (log-log)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})


def plot_time(figs: list[SessionFigures], path: Path) -> None:
    fig = _figure(10.0, 2.4 * len(figs) + 0.4)
    n = len(figs)
    for i, f in enumerate(figs):
        s = f.session
        t, amp = s.ticks["t"], float(s.trajectory["amplitude"])
        per_cycle = round(1.0 / (float(s.trajectory["frequency"]) * s.period))
        tail = slice(max(0, s.n - 2 * per_cycle), s.n)
        ax = fig.add_subplot(n, 2, 2 * i + 1)
        ax.plot(t[tail], s.ticks["theta_d"][tail], color="k", lw=1.0, label="θ_d")
        ax.plot(t[tail], s.ticks["theta_raw"][tail], color="C0", lw=0.8, label="θ encoder")
        if np.isfinite(s.ticks["theta_true"][tail]).any():
            ax.plot(t[tail], s.ticks["theta_true"][tail], color="C1", lw=0.8, ls="--", label="θ true")
        ax.set_ylabel("rad")
        ax.set_title(f"{f.label}: θ_d vs θ, last two cycles", fontsize=9)
        ax.legend(loc="upper right", fontsize=7)
        ax.grid(True, alpha=0.3)
        ax = fig.add_subplot(n, 2, 2 * i + 2)
        e_pct = s.ticks["error"] / (2 * amp) * 100
        ax.plot(t, e_pct, color="C3", lw=0.5)
        if f.window.stop > f.window.start:
            ax.axvspan(t[f.window.start], t[f.window.stop - 1], color="0.9", zorder=0, label="steady state")
            ax.legend(loc="upper right", fontsize=7)
            steady = e_pct[f.window]
            steady = steady[np.isfinite(steady)]
            if len(steady):          # the start-up transient would squash the steady state
                lo, hi = float(steady.min()), float(steady.max())
                pad = 0.6 * (hi - lo) + 1e-9
                ax.set_ylim(lo - pad, hi + pad)
        ax.set_ylabel("e (% of 2A)")
        pp = _fmt(f.encoder.pp_percent if f.encoder else None, ".4f")
        ax.set_title(f"{f.label}: e = θ_d − θ encoder (steady p-p {pp} %)", fontsize=9)
        ax.grid(True, alpha=0.3)
        if i == n - 1:
            for a in fig.axes[-2:]:
                a.set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})


def _table(figs: list[SessionFigures]) -> list[str]:
    lines = ["| session | scheme | clock | device | ticks | cycles | peak-to-peak % (encoder θ) | "
             "peak-to-peak % (true θ) | RMS error (rad) | missed deadlines | lost frames | "
             "paper Table 3 % (sim) | paper Table 4 % (exp) |",
             "|---|---|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|"]
    for f in figs:
        s = f.session
        lines.append(
            f"| {s.name}{'' if s.complete else ' (damaged)' if s.damaged else ' (torn)'} | {s.scheme} | {s.clock} | {s.meta.get('iface', '?')} "
            f"| {s.n} | {f.cycles} | {_fmt(f.encoder.pp_percent if f.encoder else None, '.4f')} "
            f"| {_fmt(f.true.pp_percent if f.true else None, '.4f')} "
            f"| {_fmt(f.encoder.rms if f.encoder else None, '.3e')} | {f.missed_deadlines} | {f.lost_frames} "
            f"| {_fmt(PAPER_TABLE3.get(s.scheme), '.4f')} | {_fmt(PAPER_TABLE4.get(s.scheme), '.4f')} |")
    return lines


def _session_notes(figs: list[SessionFigures]) -> list[str]:
    lines = []
    for f in figs:
        s = f.session
        sw = json.loads(s.meta.get("software", "{}"))
        t = s.ticks["t"]
        win = (f"t = {t[f.window.start]:.3f}–{t[f.window.stop - 1] + s.period:.3f} s"
               if f.window.stop > f.window.start else "none")
        state = "complete" if s.complete else f"{s.tear} (of {s.file_size} bytes)"
        reason = s.result.get("reason", "?") if s.result else "no result record (the run did not end cleanly)"
        c = s.counters()
        counters = ", ".join(f"{k} {v}" for k, v in c.items() if k in (
            "missed_deadlines", "missed_samples", "stale_samples", "malformed_frames", "unknown_frames",
            "voltage_clamped"))
        lines += [f"- **{s.name}** — `{s.path.name}`: {s.scheme}, clock {s.clock}, {s.meta.get('iface', '?')}, "
                  f"started {s.meta.get('start_time', '?')} on {s.meta.get('host', '?')}, "
                  f"rig {sw.get('rig', '?')} {sw.get('git_commit', '')}".rstrip(),
                  f"  - file {state}; run: {reason}; steady state {win} ({f.cycles} cycles)",
                  f"  - loop counters: {counters or 'none logged'}"]
        if s.result and "dropped" in s.result:
            lines.append(f"  - log: {s.result.get('frames')} frames, {s.result.get('ticks')} ticks, "
                         f"dropped {s.result.get('dropped')}, max writer backlog {s.result.get('max_backlog')}")
        if c and c.get("missed_deadlines", f.missed_deadlines) != f.missed_deadlines:
            lines.append(f"  - NOTE: the loop counted {c['missed_deadlines']} missed deadlines, the logged "
                         f"timing gives {f.missed_deadlines}")
    return lines


def write_report(sessions: list[Session], out_dir: Path | str) -> Path:
    """report.md and its figures in ``out_dir``; returns the report's path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = [session_figures(s) for s in sessions]
    md = ["# Closed-loop tracking report", "",
          f"{len(figs)} session(s), computed from the logged data only "
          f"(`rig report {' '.join(s.path.name for s in sessions)}`).", "",
          "## Closed-loop peak-to-peak tracking error (Table 4-style)", ""]
    md += _table(figs)
    amp = {float(s.trajectory["amplitude"]) for s in sessions}
    md += ["", "Peak-to-peak error = (max e − min e) over the steady-state window, in % of the reference's "
           f"peak-to-peak ({', '.join(f'{2 * a:g}' for a in sorted(amp))} rad); the window is the last whole "
           "reference cycles after `loop.settle_time`. *Encoder θ*: e = θ_d − θ_encoder, what a lab measures "
           "(the paper's experiment); *true θ*: against the simulator's unquantised angle. RMS is of the "
           "encoder error. Missed deadlines (real clock only): ticks whose command went out after the next "
           "tick's start; lost frames: ticks without an encoder sample. The paper's columns are its Table 3 "
           "(simulation) and Table 4 (experiment) for comparison, not inputs.", ""]
    pairs = [p for p in (_pair(figs, "zoh", "foh"), _pair(figs, "zoh+filter", "foh+filter")) if p]
    md += ["## DFT of the steady-state error (Fig. 8-style)", ""]
    if pairs:
        plot_dft(pairs, out / DFT_FIGURE)
        md += [f"![DFT of the steady-state error]({DFT_FIGURE})", ""]
        for zoh, foh in pairs:
            a0, a1, sup = suppression(zoh, foh)
            freq = zoh.session.trajectory["frequency"]
            md.append(f"- {freq:g} Hz component of the encoder error: {zoh.session.scheme} {a0:.3e} rad, "
                      f"{foh.session.scheme} {a1:.3e} rad → suppressed by **{sup:.1f} %** "
                      f"(paper, ZOH vs FOH: {PAPER_FIG8_SUPPRESSION}).")
        md += ["", "Amplitude spectrum of e = θ_d − θ_encoder over the steady-state window (its mean removed), "
               "normalised to the maximum of the ZOH session's spectrum, in %.", ""]
    else:
        md += ["No ZOH/FOH pair of sessions with a steady state: no DFT figure.", ""]
    plot_time(figs, out / TIME_FIGURE)
    md += ["## Time plots", "", f"![θ_d vs θ and e(t)]({TIME_FIGURE})", "", "## Sessions", ""]
    md += _session_notes(figs)
    path = out / "report.md"
    path.write_text("\n".join(md) + "\n", encoding="utf-8")
    return path
