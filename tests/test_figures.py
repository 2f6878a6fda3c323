"""The figures an engineer reads: every axis labelled (x with its unit), the reference frequency
marked, log floors where the data is, and long runs drawn as an envelope that keeps every peak."""
from __future__ import annotations

import numpy as np
import pytest

from rig.session.reader import load_session
from rig.session.report import (LOG_FLOOR_PERCENT, column_envelope, envelope, pair_sessions, plot_dft,
                                plot_time, session_figures)
from rig.study import fig3
from rig.study.figures import fig3_png, fig8_png
from rig.analysis.spectrum import compare_spectra
from tests.test_session import record_session

UNITS = ("(s)", "(Hz)", "(mrad)", "(rad)", "(%)", "%", "(1 = unity)")


def _labelled(fig) -> None:
    for ax in fig.axes:
        x, y = ax.get_xlabel(), ax.get_ylabel()
        assert x and y, f"axis without labels: x={x!r} y={y!r} (title {ax.get_title(loc='left') or ax.get_title()!r})"
        assert any(u in x for u in ("(s)", "(Hz)", "Hz)")), f"x label without a unit: {x!r}"
        assert any(u in y for u in UNITS), f"y label without a unit: {y!r}"
        assert "_" not in y.replace("θ_d", ""), f"a raw underscore in a y label: {y!r}"


def test_envelope_keeps_every_bin_extreme() -> None:
    t = np.arange(60000) * 1e-3
    y = np.sin(2 * np.pi * 2 * t) + (np.arange(60000) == 31234) * 5.0     # one spike
    te, ye = envelope(t, y, bins=1500)
    assert len(ye) == 2 * 1500 + 2 and ye.max() == y.max() and ye.min() == y.min()   # + the first and last samples
    assert np.all(np.diff(te) >= 0)
    short_t, short_y = envelope(t[:3000], y[:3000], bins=1500)
    assert short_y is not None and len(short_y) == 3000            # short runs drawn as they are
    y[-3] = -7.0                                  # an extreme near the end (60000 = 913 * 65 + 655: uneven runs)
    te, ye = envelope(t, y, bins=913)
    assert len(ye) == 2 * 913 + 2 and ye.max() == y.max() and ye.min() == -7.0 and np.all(np.diff(te) >= 0)
    # the whole run: from the first sample's time to the last's (no leftover ticks lumped together)
    assert te[0] == t[0] and te[-1] == t[-1] and ye[-1] == y[-1]
    runs = np.diff(np.r_[(np.arange(913) * 60000) // 913, 60000])
    assert runs.min() >= 65 and runs.max() <= 66                   # equal runs, to a sample


def test_time_plot_draws_e_up_to_the_last_tick(tmp_path) -> None:
    """A 10 s session's e(t) ends at its last tick, 9.999 s (issue 23: it ended near 9.6 s)."""
    path = tmp_path / "ten.mcap"
    record_session(path, duration=10.0, scheme="foh")
    f = session_figures(load_session(path))
    fig = plot_time([f], tmp_path / "time.png")
    e_axes = [ax for ax in fig.axes if ax.get_ylabel().startswith("e = ")]
    assert len(e_axes) == 1
    (line,) = e_axes[0].get_lines()
    x = np.asarray(line.get_xdata())
    assert x[-1] == pytest.approx(9.999, abs=1e-9) and x[0] == 0.0
    assert len(x) < 10000 / 2                            # still an envelope, not every tick
    # the promised right axis: % of 2A, the same scale as the left one in mrad
    (right,) = e_axes[0].child_axes
    assert right.get_ylabel() == "% of 2A"
    amp = float(f.session.trajectory["amplitude"])
    lo, hi = e_axes[0].get_ylim()
    assert right.get_ylim() == pytest.approx((lo * 1e-3 / (2 * amp) * 100, hi * 1e-3 / (2 * amp) * 100))


def test_fig3_curves_do_not_run_through_their_labels(tmp_path) -> None:
    T = 1e-3
    pts = fig3.measured_points(T, tuple(sorted(set(fig3.marker_freqs(T)) | {2.0})), 2.0)
    fig = fig3_png(tmp_path / "fig3.png", T, pts, 2.0)
    renderer = fig.canvas.get_renderer()
    ax = fig.axes[2]
    labels = [t for t in ax.texts if (t.get_gid() or "").startswith("label_")]
    assert len(labels) == 2
    for text in labels:
        box = text.get_window_extent(renderer).expanded(1.05, 1.2)
        for line in ax.get_lines():
            xy = line.get_transform().transform(np.column_stack(line.get_data()).astype(float))
            inside = (xy[:, 0] >= box.x0) & (xy[:, 0] <= box.x1) & (xy[:, 1] >= box.y0) & (xy[:, 1] <= box.y1)
            assert not inside.any(), f"{line.get_label()!r} runs through {text.get_text()!r}"


def test_column_envelope_keeps_each_columns_extremes_and_sparse_points() -> None:
    f = np.arange(1, 30001) / 60.0                       # a 60 s spectrum's bins, drawn on a log axis
    y = np.abs(np.sin(f * 7.3)) + 1e-3
    y[25000] = 50.0
    col = np.floor(np.log10(f / f[0]) / np.log10(f[-1] / f[0]) * 600).astype(np.int64)
    x2, y2 = column_envelope(f, y, col)
    assert len(y2) < len(y) / 10
    assert np.all(np.diff(x2) >= 0)
    for c in np.unique(col):                             # every column: the same min and max
        assert y2[np.isin(x2, f[col == c])].min() == y[col == c].min()
        assert y2[np.isin(x2, f[col == c])].max() == y[col == c].max()
    sparse = np.bincount(col)[col] <= 2                  # low band: one or two bins per column, kept as they are
    assert sparse[:20].all() and np.isin(f[sparse], x2).all() and np.isin(y[sparse], y2).all()


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    d = tmp_path_factory.mktemp("fig")
    paths = []
    for scheme in ("zoh", "foh"):
        record_session(d / f"{scheme}.mcap", duration=3.0, scheme=scheme)
        paths.append(d / f"{scheme}.mcap")
    return [session_figures(load_session(p)) for p in paths]


def test_report_figures_are_labelled_with_units(pair, tmp_path) -> None:
    pairs, unmatched = pair_sessions(pair)
    assert len(pairs) == 1 and not unmatched
    fig = plot_dft(pairs, tmp_path / "dft.png")
    _labelled(fig)
    log_axes = [ax for ax in fig.axes if ax.get_yscale() == "log"]
    assert log_axes and all(ax.get_ylim()[0] >= LOG_FLOOR_PERCENT * 0.1 for ax in log_axes)   # no 1e-14 floor
    fig = plot_time(pair, tmp_path / "time.png")
    _labelled(fig)
    assert any("A = 0.1 rad" in ax.get_xlabel() for ax in fig.axes)          # the % base, stated
    titles = [ax.get_title(loc="left") for ax in fig.axes if ax.get_title(loc="left")]
    assert titles == [f"{f.name} — {f.session.scheme}, sim clock, embedded, 3 s: steady p-p error "
                      f"{f.encoder.pp_percent:.4f} % of 2A (encoder)" for f in pair]


def test_study_figures_are_labelled_and_mark_the_reference(tmp_path) -> None:
    T = 1e-3
    pts = fig3.measured_points(T, (1.0, 2.0, 10.0), 2.0)
    fig = fig3_png(tmp_path / "fig3.png", T, pts, 2.0)
    _labelled(fig)
    assert all(ax.get_xscale() == "log" and ax.get_xlim()[0] <= 1.0 for ax in fig.axes)   # 2 Hz is visible
    assert any("at 2 Hz" in t.get_text() for ax in fig.axes for t in ax.texts)
    t = np.arange(2000) * T
    ref = 1e-3 * np.sin(2 * np.pi * 2 * t) + 1e-4 * np.sin(2 * np.pi * 10 * t)
    comp = compare_spectra(0.1 * ref, ref, T, 2.0)
    _labelled(fig8_png(tmp_path / "fig8.png", {"foh": comp}, "zoh", "Fig. 8"))


@pytest.mark.parametrize("rows", [0, 1, 2, 40])
def test_time_plot_of_a_session_with_almost_no_ticks(pair, tmp_path, rows) -> None:
    """A torn or damaged file may hold a handful of tick rows, or none: the report still draws."""
    import dataclasses
    s = pair[0].session
    cut = dataclasses.replace(s, ticks={k: v[:rows] for k, v in s.ticks.items()})
    f = session_figures(cut)
    fig = plot_time([f, pair[1]], tmp_path / "time.png")
    assert (tmp_path / "time.png").stat().st_size > 1000
    _labelled(fig)
