"""Table 4-style experiment reports computed from session files only.

Each session's figures come from its own logged tick rows and resolved config through
rig/analysis/stats.py (the same steady-state window and peak-to-peak measure as `rig run`'s
summary), so a report of an old session reproduces exactly. Writes report.md with a
Table 4-style table beside the paper's Table 3/4 values, a Fig. 8-style DFT of the
steady-state error (ZOH vs FOH, normalised to the ZOH maximum) and time plots.
"""
from __future__ import annotations

import math
import shlex
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.analysis.spectrum import ErrorSpectrum, error_spectrum
from rig.analysis.stats import ErrorStats, overrun, steady_state
from rig.output import OutputTarget, check_folder, make_folder, write_file, write_text
from rig.session.conditions import bring_up_stop, conditions, damage_line, is_damaged, meta_json
from rig.session.reader import Session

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
    name: str = ""                      # the session's name in the report (file stem, parent folders if needed)


def session_figures(s: Session, name: str | None = None) -> SessionFigures:
    loop, traj = s.loop, s.trajectory
    T, amp, freq = s.period, float(traj["amplitude"]), float(traj["frequency"])
    t = s.ticks["t"]
    if len(t) and not np.isfinite(t).all():     # older files: a fault's last row had no time
        t = np.where(np.isfinite(t), t, s.ticks["k"] * T)
    ss = steady_state(s.ticks, float(loop["settle_time"]), freq, T, amp, t=t)
    # the loop's own missed-deadline rule (rig.analysis.stats.overrun), real clock only
    if s.clock == "real":
        missed = int(np.sum(overrun(s.ticks["lateness"], s.ticks["latency"], T) > 0.0))
    else:
        missed = 0
    return SessionFigures(s, ss.window, ss.cycles, ss.encoder, ss.true, missed, int(np.sum(s.ticks["missed"])),
                          s.name if name is None else name)


def encoder_spectrum(fig: SessionFigures) -> ErrorSpectrum:
    """rig.analysis.spectrum's spectrum (rad) of the steady-state encoder error, lost frames left out.

    The window is a whole number of reference cycles, so the reference frequency falls on the
    bin of index ``fig.cycles`` and does not leak.
    """
    e = fig.session.ticks["error"][fig.window]
    return error_spectrum(e[np.isfinite(e)], fig.session.period)


def _fmt(x: float | None, spec: str) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


# ---------------------------------------------------------------- ZOH/FOH pairs for the DFT

PAIRS = (("zoh", "foh"), ("zoh+filter", "foh+filter"))


@dataclass(frozen=True)
class Pair:
    """Two sessions whose error spectra compare bin for bin: same clock, device and duration."""

    ref: SessionFigures      # the ZOH-type session, the spectra's normalisation
    other: SessionFigures    # its FOH counterpart

    @property
    def setting(self) -> str:
        return setting(self.ref)


def setting(f: SessionFigures) -> str:
    s = f.session
    return f"{s.clock} clock, {s.meta.get('iface', '?')}, {s.n * s.period:g} s"


def _pair_key(f: SessionFigures) -> tuple:
    s = f.session
    return (s.clock, s.meta.get("iface", "?"), s.n, s.period, float(s.trajectory["frequency"]))


def pair_sessions(figs: list[SessionFigures]) -> tuple[list[Pair], list[tuple[SessionFigures, str]]]:
    """ZOH/FOH pairs of sessions with the same clock, device, duration (ticks) and period, in the
    order given; every other session with the reason it has no DFT partner."""
    pairs: list[Pair] = []
    unmatched: list[tuple[SessionFigures, str]] = []
    pairable = {s for pair in PAIRS for s in pair}
    for f in figs:
        if f.session.scheme not in pairable:
            unmatched.append((f, f"{f.session.scheme} is not one of the ZOH/FOH pairs"))
        elif f.encoder is None or f.cycles == 0:
            unmatched.append((f, "no steady-state window"))
    usable = [f for f in figs if f.session.scheme in pairable and f.encoder is not None and f.cycles > 0]
    for a, b in PAIRS:
        groups: dict[tuple, tuple[list[SessionFigures], list[SessionFigures]]] = {}
        for f in usable:
            if f.session.scheme in (a, b):
                groups.setdefault(_pair_key(f), ([], []))[f.session.scheme == b].append(f)
        for refs, others in groups.values():
            pairs += [Pair(r, o) for r, o in zip(refs, others)]
            for f in refs[len(others):]:
                unmatched.append((f, f"no {b} session with the same clock, device and duration ({setting(f)})"))
            for f in others[len(refs):]:
                unmatched.append((f, f"no {a} session with the same clock, device and duration ({setting(f)})"))
    order = {id(f): i for i, f in enumerate(figs)}
    unmatched.sort(key=lambda u: order[id(u[0])])
    return pairs, unmatched


def suppression(zoh: SessionFigures, foh: SessionFigures) -> tuple[float, float, float]:
    """Reference-frequency error amplitude of each (rad) and FOH's suppression of it, %."""
    a0 = float(encoder_spectrum(zoh).amplitude[zoh.cycles])
    a1 = float(encoder_spectrum(foh).amplitude[foh.cycles])
    return a0, a1, (1.0 - a1 / a0) * 100.0


# ---------------------------------------------------------------- figures (Agg, fixed layout, no tight_layout)

DPI = 100
LOG_FLOOR_PERCENT = 1e-4     # 120 dB below the ZOH maximum: below it is the FFT's rounding, not the rig
# a long e(t) is drawn as the min/max of 2 runs per pixel column: every extreme exact, the band as solid
# as the full line's (1 run per column leaves it visibly lighter), a tenth of the points to stroke
ENVELOPE_BINS_PER_COLUMN = 2
PNG_COMPRESS_LEVEL = 3       # zlib level: the same pixels; PIL's default 6 takes ~1.5x as long for a file 2 % smaller


def _figure(width: float, height: float):
    from rig.analysis.plot_canvas import new_figure
    return new_figure(width, height, DPI)


def _pixel_columns(fig, ax) -> int:
    """How many pixel columns the axes ``ax`` spans in the saved PNG (at least 1)."""
    return max(1, math.ceil(ax.get_position().width * fig.get_figwidth() * fig.dpi))


def _rows_layout(fig, rows: int, row_in: float, top_in: float = 0.45, bottom_in: float = 0.5,
                 gap_in: float = 0.85, left_in: float = 0.85, right_in: float = 0.3) -> None:
    """Fixed margins in inches (tight_layout measures every text: slow, and it gives up on tall figures)."""
    w, h = fig.get_size_inches()
    axes_in = row_in - gap_in
    fig.subplots_adjust(left=left_in / w, right=1 - right_in / w, top=1 - top_in / h, bottom=bottom_in / h,
                        hspace=gap_in / axes_in if rows > 1 else 0.2, wspace=0.32)


def _few_ticks(ax, nbins: int = 4) -> None:
    """Few tick labels per axis: readable, and each tick is a costly artist to draw."""
    from matplotlib.ticker import MaxNLocator
    ax.xaxis.set_major_locator(MaxNLocator(nbins))
    ax.yaxis.set_major_locator(MaxNLocator(nbins))


def _save(fig, path: Path, target: OutputTarget | None = None) -> None:
    # no version stamp: a re-run gives the same bytes
    t = target or OutputTarget("-o")
    with write_file(path, t.flag, t.force, t.inputs) as f:
        fig.savefig(f, format="png", metadata={"Software": None}, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})


def envelope(t: np.ndarray, y: np.ndarray, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) reduced to the min and max of each of ``bins`` runs of (almost) equal length, in time
    order, between the first and the last sample as they are: with at least one run per pixel
    column, what the full line shows anyway (every run's extremes are exact, so no peak is lost),
    at a fraction of the drawing cost, and over the whole run. Short series stay as they are."""
    n = len(y)
    if bins < 1 or n < 4 * bins:
        return t, y
    starts = (np.arange(bins, dtype=np.int64) * n) // bins          # every run 4 samples or more
    lo, hi = np.fmin.reduceat(y, starts), np.fmax.reduceat(y, starts)   # an all-NaN run stays a gap
    mid = t[starts + np.diff(np.r_[starts, n]) // 2]
    tt = np.concatenate((t[:1], np.repeat(mid, 2), t[-1:]))
    yy = np.concatenate((y[:1], np.column_stack((lo, hi)).ravel(), y[-1:]))
    return tt, yy


def column_envelope(x: np.ndarray, y: np.ndarray, column: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) with every run of more than two points in one ``column`` (non-decreasing ints, one per
    point) replaced by its min and max at the run's middle x; sparser runs stay as they are. For a
    log-frequency axis, where the high band packs thousands of bins into each pixel column."""
    n = len(y)
    if n < 3:
        return x, y
    starts = np.flatnonzero(np.r_[True, column[1:] != column[:-1]])
    counts = np.diff(np.r_[starts, n])
    dense = counts > 2
    if not dense.any():
        return x, y
    raw = np.repeat(~dense, counts)                       # points of the sparse runs, kept
    s, c = starts[dense], counts[dense]
    lo, hi = np.minimum.reduceat(y, starts)[dense], np.maximum.reduceat(y, starts)[dense]
    mid = x[s + c // 2]
    key = np.concatenate((np.flatnonzero(raw).astype(float), s + 0.25, s + 0.5))     # file order
    order = np.argsort(key, kind="stable")
    return (np.concatenate((x[raw], mid, mid))[order], np.concatenate((y[raw], lo, hi))[order])


def _log_columns(x: np.ndarray, lo: float, hi: float, columns: int) -> np.ndarray:
    """Each x's column of ``columns`` equal columns of a log axis from ``lo`` to ``hi``."""
    return np.floor((np.log10(x) - math.log10(lo)) / (math.log10(hi) - math.log10(lo)) * columns).astype(np.int64)


def plot_dft(pairs: list[Pair], path: Path, target: OutputTarget | None = None):
    """One row per pair: the band up to 10 f (linear) and the full band (log-log); returns the figure."""
    fig = _figure(10.5, 3.3 * len(pairs) + 0.25)
    _rows_layout(fig, len(pairs), 3.3, top_in=0.55, right_in=1.75)
    for row, pair in enumerate(pairs):
        zoh, foh = pair.ref, pair.other
        sz = encoder_spectrum(zoh)
        fz, az, af = sz.freqs, sz.amplitude, encoder_spectrum(foh).amplitude
        norm = az[1:].max()
        freq = float(zoh.session.trajectory["frequency"])
        a0, a1, sup = suppression(zoh, foh)
        ref_name, other_name = zoh.name, foh.name
        for col, log in enumerate((False, True)):
            ax = fig.add_subplot(len(pairs), 2, 2 * row + col + 1)
            yz, yf = az[1:] / norm * 100, af[1:] / norm * 100
            xz = xf = fz[1:]
            if log:
                yz, yf = np.maximum(yz, LOG_FLOOR_PERCENT), np.maximum(yf, LOG_FLOOR_PERCENT)
                # min/max per (half) pixel column of the log axis: every peak kept, a fraction of the points
                cols = _log_columns(xz, fz[1], 0.5 / zoh.session.period,
                                    ENVELOPE_BINS_PER_COLUMN * _pixel_columns(fig, ax))
                (xz, yz), (xf, yf) = column_envelope(xz, yz, cols), column_envelope(xf, yf, cols)
            else:
                # the band drawn (up to 10 f) and the first bin past it; the rest would be clipped
                stop = int(np.searchsorted(xz, 10.0 * freq, side="right")) + 1
                xz, yz, xf, yf = xz[:stop], yz[:stop], xf[:stop], yf[:stop]
            ax.plot(xz, yz, color="0.55", lw=0.6 if log else 1.0, label=zoh.session.scheme.upper())
            ax.plot(xf, yf, color="k", lw=0.6 if log else 1.6, label=foh.session.scheme.upper())
            if log:
                ax.set_xscale("log")
                ax.set_yscale("log")
                ax.set_xlim(fz[1], 0.5 / zoh.session.period)
                ax.set_ylim(LOG_FLOOR_PERCENT * 0.5, 300)
                ax.set_xlabel(f"frequency (Hz), full band; floor {LOG_FLOOR_PERCENT:g} %")
                ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
            else:
                ax.set_xlim(0, 10.0 * freq)
                top = float(max(yz[xz <= 10 * freq].max(), yf[xf <= 10 * freq].max()))
                ax.set_ylim(-0.03 * top, 1.08 * top)
                ax.axvline(freq, color="C3", lw=0.6, ls=":", zorder=0)
                ax.set_title(f"{ref_name} vs {other_name} ({pair.setting}): {freq:g} Hz component "
                             f"{a0 * 1e3:.3f} → {a1 * 1e3:.3f} mrad ({-sup:+.1f} %)", fontsize=9, loc="left")
                ax.set_xlabel("frequency (Hz)")
            ax.set_ylabel(f"|E(f)|, % of max |E| of {zoh.session.scheme.upper()}", fontsize=8)
            ax.grid(True, which="major", alpha=0.3)
    _save(fig, path, target)
    return fig


def _peak_zoom(t: np.ndarray, theta_d: np.ndarray, tail: slice, half_width: int) -> slice:
    """±half_width ticks around the last maximum of θ_d in ``tail`` (where the curves separate most)."""
    seg = theta_d[tail]
    k = tail.start + int(np.argmax(np.where(np.isfinite(seg), seg, -np.inf)))
    return slice(max(tail.start, k - half_width), min(tail.stop, k + half_width + 1))


def plot_time(figs: list[SessionFigures], path: Path, target: OutputTarget | None = None):
    """One row per session: the last two cycles, a zoom at a peak, e(t) over the run; returns the figure."""
    n = len(figs)
    row_in = 2.6
    fig = _figure(12.0, row_in * n + 0.45)
    gs = fig.add_gridspec(n, 3, width_ratios=(1.25, 0.8, 1.7))
    _rows_layout(fig, n, row_in, top_in=0.75, gap_in=0.95, right_in=0.85)
    for i, f in enumerate(figs):
        s = f.session
        amp = float(s.trajectory["amplitude"])
        t = s.ticks["t"]
        if not np.isfinite(t).all():           # older or damaged files: rows without a time
            t = np.where(np.isfinite(t), t, s.ticks["k"] * s.period)
        if s.n < 2:                            # a torn or damaged file with (almost) no tick rows
            for col, (xl, yl) in enumerate((("t (s)", "θ (mrad)"), ("t (s), zoom at the peak", "θ (mrad)"),
                                            ("t (s)", "e = θ_d − θ enc. (mrad)"))):
                ax = fig.add_subplot(gs[i, col])
                ax.set_xlabel(xl)
                ax.set_ylabel(yl)
                if col == 0:
                    ax.set_title(f"{f.name} — {s.scheme}: {s.n} tick rows in the file, nothing to plot",
                                 fontsize=9, loc="left")
            continue
        per_cycle = round(1.0 / (float(s.trajectory["frequency"]) * s.period))
        tail = slice(max(0, s.n - 2 * per_cycle), s.n)
        theta_d, theta_raw, theta_true = (s.ticks[k] * 1e3 for k in ("theta_d", "theta_raw", "theta_true"))
        has_true = bool(np.isfinite(theta_true[tail]).any())
        pp = _fmt(f.encoder.pp_percent if f.encoder else None, ".4f")
        # 1: the last two cycles
        ax = fig.add_subplot(gs[i, 0])
        ax.plot(t[tail], theta_d[tail], color="k", lw=1.0, label="θ_d")
        ax.plot(t[tail], theta_raw[tail], color="C0", lw=0.8, label="θ encoder")
        if has_true:
            ax.plot(t[tail], theta_true[tail], color="C1", lw=0.8, ls="--", label="θ true")
        zoom = _peak_zoom(t, theta_d, tail, max(3, round(0.012 / s.period)))
        ax.axvspan(t[zoom.start], t[zoom.stop - 1], color="C2", alpha=0.25, lw=0)
        ax.set_ylabel("θ (mrad)")
        ax.set_xlabel("t (s)")
        ax.grid(True, alpha=0.3)
        _few_ticks(ax)
        ax.set_title(f"{f.name} — {s.scheme}, {setting(f)}: steady p-p error {pp} % of 2A (encoder)",
                     fontsize=9, loc="left")
        # 2: zoom on the peak (green band), where encoder steps and the true angle separate
        ax = fig.add_subplot(gs[i, 1])
        ax.plot(t[zoom], theta_d[zoom], color="k", lw=1.2, label="θ_d")
        ax.plot(t[zoom], theta_raw[zoom], color="C0", lw=1.0, drawstyle="steps-post", label="θ encoder")
        if has_true:
            ax.plot(t[zoom], theta_true[zoom], color="C1", lw=1.0, ls="--", label="θ true")
        ax.set_xlabel("t (s), zoom at the peak")
        ax.set_ylabel("θ (mrad)")
        ax.grid(True, alpha=0.3)
        _few_ticks(ax, 3)
        ax.ticklabel_format(axis="both", useOffset=False)
        if i == 0:
            fig.legend(handles=ax.get_lines(), loc="upper center", ncol=3, fontsize=9, frameon=False,
                       bbox_to_anchor=(0.5, 1 - 0.05 / fig.get_size_inches()[1]))
        # 3: the encoder error over the whole run, in mrad; right axis in % of 2A
        ax = fig.add_subplot(gs[i, 2])
        e_mrad = s.ticks["error"] * 1e3
        te, ee = envelope(t, e_mrad, ENVELOPE_BINS_PER_COLUMN * _pixel_columns(fig, ax))
        ax.plot(te, ee, color="C3", lw=0.5)
        if f.window.stop > f.window.start:
            ax.axvspan(t[f.window.start], t[f.window.stop - 1], color="0.9", zorder=0)
            steady = e_mrad[f.window]
            steady = steady[np.isfinite(steady)]
            if len(steady):          # the start-up transient would squash the steady state
                lo, hi = float(steady.min()), float(steady.max())
                pad = 0.35 * (hi - lo) + 1e-6
                ax.set_ylim(lo - pad, hi + pad)
        rad_per_count = 2 * math.pi / float(s.config["can"]["encoder_counts_per_rev"])
        ax.set_ylabel("e = θ_d − θ enc. (mrad)", fontsize=8)
        per_mrad = 100.0 / (2 * amp * 1e3)            # % of 2A per mrad: the right axis
        right = ax.secondary_yaxis("right", functions=(lambda m, k=per_mrad: m * k, lambda p, k=per_mrad: p / k))
        right.set_ylabel("% of 2A", fontsize=8)
        ax.set_xlabel(f"t (s); grey: steady state; 1 mrad = {100.0 / (2 * amp * 1e3):.3g} % of 2A (A = {amp:g} rad); "
                      f"1 count = {rad_per_count * 1e3:.3f} mrad", fontsize=8)
        ax.grid(True, alpha=0.3)
        _few_ticks(ax, 5)
    _save(fig, path, target)
    return fig


def session_labels(sessions: list[Session]) -> list[str]:
    """Each session's name: the file's stem, or with as many parent folders as tell equal stems apart."""
    out: list[str] = []
    for s in sessions:
        parts = s.path.parts
        for depth in range(1, len(parts) + 1):
            label = "/".join(parts[-depth:])[: -len(s.path.suffix) or None]
            if sum(1 for o in sessions if o.path.parts[-depth:] == parts[-depth:]) == 1 or depth == len(parts):
                break
        out.append(label)
    return out


def _table(figs: list[SessionFigures]) -> list[str]:
    lines = ["| session | scheme | clock | device | ticks | cycles | peak-to-peak % (encoder θ) | "
             "peak-to-peak % (true θ) | RMS error (rad) | missed deadlines | lost frames | "
             "paper Table 3 % (sim) | paper Table 4 % (exp) |",
             "|---|---|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|"]
    for f in figs:
        s = f.session
        stopped = bring_up_stop(s)
        if stopped:
            lines.append(f"| {f.name} | {s.scheme} | {s.clock} | {s.meta.get('iface', '?')} | {s.n} | "
                         f"{stopped} |" + " |" * 7)
            continue
        mark = " (damaged)" if is_damaged(s) else "" if s.complete else " (torn)"
        lines.append(
            f"| {f.name}{mark} | {s.scheme} | {s.clock} | {s.meta.get('iface', '?')} "
            f"| {s.n} | {f.cycles} | {_fmt(f.encoder.pp_percent if f.encoder else None, '.4f')} "
            f"| {_fmt(f.true.pp_percent if f.true else None, '.4f')} "
            f"| {_fmt(f.encoder.rms if f.encoder else None, '.3e')} | {f.missed_deadlines} | {f.lost_frames} "
            f"| {_fmt(PAPER_TABLE3.get(s.scheme), '.4f')} | {_fmt(PAPER_TABLE4.get(s.scheme), '.4f')} |")
    return lines


def _session_notes(figs: list[SessionFigures]) -> list[str]:
    lines = []
    for f in figs:
        s = f.session
        sw = meta_json(s, "software")
        t = s.ticks["t"]
        win = (f"t = {t[f.window.start]:.3f}–{t[f.window.stop - 1] + s.period:.3f} s"
               if f.window.stop > f.window.start else "none")
        state = "complete" if s.complete else f"{s.tear} (of {s.file_size} bytes)"
        reason = s.result.get("reason", "?") if s.result else "no result record (the run did not end cleanly)"
        c = s.counters()
        counters = ", ".join(f"{k} {v}" for k, v in c.items() if k in (
            "missed_deadlines", "missed_samples", "stale_samples", "malformed_frames", "unknown_frames",
            "voltage_clamped"))
        lines += [f"- **{f.name}** — `{s.path}`: {s.scheme}, clock {s.clock}, {s.meta.get('iface', '?')}, "
                  f"started {s.meta.get('start_time', '?')} on {s.meta.get('host', '?')}, "
                  f"rig {sw.get('rig', '?')} {sw.get('git_commit', '')}".rstrip(),
                  f"  - config: `{s.meta.get('config_dir', '?')}`",
                  f"  - conditions: {conditions(s)}",
                  f"  - file {state}; run: {reason}; steady state {win} ({f.cycles} cycles)",
                  f"  - loop counters: {counters or 'none logged'}"]
        stopped, damage = bring_up_stop(s), damage_line(s)
        if stopped:
            lines.append(f"  - {stopped} (no tick ran: no figures; its events are the record)")
        if damage:
            lines.append(f"  - {damage.removeprefix(f'{s.path}: ')}")
        if s.result and "dropped" in s.result:
            lines.append(f"  - log: {s.result.get('frames')} frames, {s.result.get('ticks')} ticks, "
                         f"dropped {s.result.get('dropped')}, max writer backlog {s.result.get('max_backlog')}")
        if c and c.get("missed_deadlines", f.missed_deadlines) != f.missed_deadlines:
            lines.append(f"  - NOTE: the loop counted {c['missed_deadlines']} missed deadlines, the logged "
                         f"timing gives {f.missed_deadlines}")
    return lines


def _dft_section(figs: list[SessionFigures], out: Path, target: "OutputTarget | None" = None) -> list[str]:
    pairs, unmatched = pair_sessions(figs)
    md = ["## DFT of the steady-state error (Fig. 8-style)", ""]
    if pairs:
        plot_dft(pairs, out / DFT_FIGURE, target)
        md += [f"![DFT of the steady-state error]({DFT_FIGURE})", "",
               "Sessions are paired only with the same clock, device and duration (so the spectra share their "
               "bins):", ""]
        for p in pairs:
            a0, a1, sup = suppression(p.ref, p.other)
            freq = p.ref.session.trajectory["frequency"]
            md.append(f"- **{p.ref.name}** ({p.ref.session.scheme}) vs **{p.other.name}** ({p.other.session.scheme}), "
                      f"{p.setting}: {freq:g} Hz component of the encoder error {a0:.3e} → {a1:.3e} rad, "
                      f"suppressed by **{sup:.1f} %**.")
        if any(p.ref.session.scheme == "zoh" for p in pairs):
            md += ["", f"The paper's Fig. 8 (ZOH vs FOH, experiment) shows a suppression of {PAPER_FIG8_SUPPRESSION}."]
        md += ["", "Amplitude spectrum of e = θ_d − θ_encoder over the steady-state window (its mean removed), "
               "in % of the maximum of the ZOH-type session's spectrum; on the log-log panel, components below "
               f"{LOG_FLOOR_PERCENT:g} % (the FFT's rounding for a periodic error) are drawn on that floor.", ""]
    else:
        md += ["No ZOH/FOH pair of sessions with the same clock, device and duration and a steady state: "
               "no DFT figure.", ""]
    if unmatched:
        md += ["Not paired:", ""] + [f"- {f.name} ({f.session.scheme}): {why}" for f, why in unmatched] + [""]
    return md


REPORT_FILE = "report.md"
OUTPUTS = (REPORT_FILE, DFT_FIGURE, TIME_FIGURE)      # what a report folder holds (rig.output's check)


def write_report(sessions: list[Session], out_dir: Path | str, force: bool = False, flag: str = "-o") -> Path:
    """report.md and its figures in ``out_dir``; returns the report's path. rig.output's rule: a
    folder holding an earlier report is refused unless ``force`` (OutputRefused, naming ``flag``);
    the sessions themselves are never replaced."""
    out = Path(out_dir)
    inputs = tuple(s.path for s in sessions)
    check_folder(out, flag, OUTPUTS, force, inputs)
    make_folder(out)
    target = OutputTarget(flag, force, inputs)
    every = [session_figures(s, name) for s, name in zip(sessions, session_labels(sessions))]
    figs = [f for f in every if bring_up_stop(f.session) is None]   # bring-up stops: listed, not drawn
    command = " ".join(["rig", "report"] + [shlex.quote(str(s.path)) for s in sessions] + ["-o", shlex.quote(str(out))])
    md = ["# Closed-loop tracking report", "",
          f"{len(figs)} session(s), computed from the logged data only (`{command}`).", "",
          "## Closed-loop peak-to-peak tracking error (Table 4-style)", ""]
    md += _table(every)
    amp = {float(s.trajectory["amplitude"]) for s in sessions}
    md += ["", "Peak-to-peak error = (max e − min e) over the steady-state window, in % of the reference's "
           f"peak-to-peak 2A ({', '.join(f'{2 * a:g}' for a in sorted(amp))} rad); the window is the last whole "
           "reference cycles after `loop.settle_time`. *Encoder θ*: e = θ_d − θ_encoder, what a lab measures "
           "(the paper's experiment); *true θ*: against the simulator's unquantised angle. RMS is of the "
           "encoder error. Missed deadlines (real clock only): ticks whose command went out after the next "
           "tick's start; lost frames: ticks without an encoder sample. The paper's columns are its Table 3 "
           "(simulation) and Table 4 (experiment) for comparison, not inputs.", ""]
    md += _dft_section(figs, out, target)
    md += ["## Time plots", ""]
    if figs:
        plot_time(figs, out / TIME_FIGURE, target)
        md += [f"![θ_d vs θ and e(t)]({TIME_FIGURE})", ""]
    else:
        md += ["No session ran its loop: no time plots.", ""]
    md += [

           "Per session: θ_d, θ encoder and θ true over the last two reference cycles (mrad); the green band "
           "zoomed, at the last peak, where the encoder's count steps and the true angle separate; and "
           "e = θ_d − θ_encoder over the whole run in mrad (right axis: % of 2A), scaled to the steady-state "
           "window (grey).", "", "## Sessions", ""]
    md += _session_notes(every)
    path = out / REPORT_FILE
    write_text(path, "\n".join(md) + "\n", flag, force, inputs)
    return path
