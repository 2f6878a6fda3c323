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
from rig.spectrum import compare_spectra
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
    assert len(ye) == 3000 and ye.max() == y.max() and ye.min() == y.min()
    assert np.all(np.diff(te) >= 0)
    short_t, short_y = envelope(t[:3000], y[:3000], bins=1500)
    assert short_y is not None and len(short_y) == 3000            # short runs drawn as they are
    y[-3] = -7.0                                  # an extreme in the last, shorter run (60000 = 913 * 65 + 655)
    te, ye = envelope(t, y, bins=913)
    assert len(ye) == 2 * 914 and ye.max() == y.max() and ye.min() == -7.0 and np.all(np.diff(te) >= 0)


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
