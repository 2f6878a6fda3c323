"""summary.md and its plots: each metric against each swept axis, one line per sensing scheme."""
from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

from rig.output import write_file, write_text
from rig.sweep.spec import SweepSpec

PLOTTED = (("pp_encoder_pct", "pp error vs encoder θ (%)"), ("pp_true_pct", "pp error vs true θ (%)"))
SCHEME = "sensing.scheme"


def _numeric(values: list[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


def _slug(path: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", path)


def axis_table(axis: str, rows: list[dict[str, Any]], metric: str) -> tuple[list[Any], list[str], dict]:
    """Mean/min/max of ``metric`` over the completed runs, by (axis value, scheme)."""
    xs: list[Any] = []
    schemes: list[str] = []
    cells: dict[tuple[Any, str], list[float]] = {}
    for r in rows:
        x, s, v = r["values"].get(axis), r["scheme"], r["metrics"].get(metric)
        if x not in xs:
            xs.append(x)
        if s not in schemes:
            schemes.append(s)
        if r["metrics"].get("exit_code") == 0 and v is not None and math.isfinite(v):
            cells.setdefault((_key(x), s), []).append(v)
    if _numeric(xs):
        xs = sorted(xs)
    stats = {k: (sum(v) / len(v), min(v), max(v), len(v)) for k, v in cells.items()}
    return xs, schemes, stats


# units of the config paths a sweep varies, by the path's last name (rig.plant's parameters) or its suffix
_SUFFIX_UNITS = (("_hz", "Hz"), ("_ms", "ms"), ("_us", "µs"), ("_s", "s"), ("_rate", "per frame"))
_NAME_UNITS = {"gains": "V/rad, V·s/rad", "amplitude": "rad", "frequency": "Hz", "duration": "s", "period": "s",
               "settle_time": "s", "max_angle_error": "rad", "max_velocity_error": "rad/s",
               "max_feedback_voltage": "V", "voltage_limit": "V", "initial_angle": "rad",
               "initial_velocity": "rad/s", "foh_lead": "ticks"}


def axis_label(axis: str) -> str:
    """The swept path with its unit, e.g. ``sim.plant.J (kg m^2)``; a path with no unit (a scheme,
    a switch, a ratio) stays as it is."""
    from rig.plant import UNITS
    name = axis.rsplit(".", 1)[-1]
    unit = UNITS.get(name) if axis.split(".")[-2:-1] == ["plant"] else None
    unit = unit or _NAME_UNITS.get(name) or next((u for suffix, u in _SUFFIX_UNITS if name.endswith(suffix)), None)
    return f"{axis} ({unit})" if unit else axis


def _key(x: Any) -> Any:
    return tuple(x) if isinstance(x, list) else x


def plot_axis(path: Path, axis: str, rows: list[dict[str, Any]], random_axis: bool, log_x: bool):
    """The PNG of each metric against ``axis``; returns the figure."""
    from rig.analysis.plot_canvas import new_figure
    width, height = 5.2 * len(PLOTTED), 3.8
    fig = new_figure(width, height, 110)
    # fixed margins in inches: a constrained layout measures every text and costs as much as the drawing
    # the legend right of the plots, never on a line or band
    fig.subplots_adjust(left=0.75 / width, right=1 - 1.45 / width, bottom=0.85 / height, top=1 - 0.4 / height,
                        wspace=0.75 / ((width - 0.75 - 1.45 - 0.75 * (len(PLOTTED) - 1)) / len(PLOTTED)))
    axes = fig.subplots(1, len(PLOTTED))
    for ax, (metric, label) in zip(axes, PLOTTED):
        xs, schemes, stats = axis_table(axis, rows, metric)
        numeric = _numeric(xs)
        pos = {(_key(x)): (x if numeric else i) for i, x in enumerate(xs)}
        for s in schemes:
            pts = [(pos[_key(x)], stats[(_key(x), s)]) for x in xs if (_key(x), s) in stats]
            if not pts:
                continue
            px = [p[0] for p in pts]
            mean = [p[1][0] for p in pts]
            if random_axis:
                ax.plot(px, mean, "o", ms=3, label=s)
            elif len(pts) == 1:         # e.g. the scheme axis: one point per scheme, bar = min–max
                (m, lo, hi, _), = [p[1] for p in pts]
                # max(0, ·): the mean of equal values may round past them
                ax.errorbar(px, [m], yerr=[[max(0.0, m - lo)], [max(0.0, hi - m)]], fmt="o", capsize=4, label=s)
            else:
                line, = ax.plot(px, mean, "o-", label=s)
                lo, hi = [p[1][1] for p in pts], [p[1][2] for p in pts]
                if any(h > l for l, h in zip(lo, hi)):
                    ax.fill_between(px, lo, hi, color=line.get_color(), alpha=0.15, lw=0)
        if not numeric:
            ax.set_xticks(range(len(xs)), [_fmt(x) for x in xs], rotation=30 if len(xs) > 4 else 0)
        if log_x and numeric:
            ax.set_xscale("log")
        ax.set_xlabel(axis_label(axis))
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        if not ax.get_legend_handles_labels()[0]:   # nothing to plot: say so rather than leave a blank frame
            ax.text(0.5, 0.5, "no completed run with a value", ha="center", va="center", transform=ax.transAxes)
    handles: dict[str, Any] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    if handles:
        fig.legend(list(handles.values()), list(handles), title="scheme", fontsize=8, frameon=False,
                   loc="center right")
    what = "each point a random sample" if random_axis else "band: min–max"
    fig.suptitle(f"{axis}: mean over the other axes and repeats ({what}), completed runs only", fontsize=9)
    with write_file(path, "--out", force=True) as f:      # rig sweep checked the folder first
        fig.savefig(f, format="png")
    return fig


def write_summary(out_dir: Path, spec: SweepSpec, source: str, rows: list[dict[str, Any]], info: dict[str, Any]) -> Path:
    """rows: {run_id, values, scheme, metrics} in plan order."""
    refused = [r for r in rows if r["metrics"]["reason"].startswith("refused")]
    stopped = [r for r in rows if r not in refused and r["metrics"]["exit_code"] != 0]
    lines = [f"# Sweep: {source}", "",
             f"{len(rows)} runs: {len(rows) - len(refused) - len(stopped)} completed, {len(stopped)} stopped before "
             f"the end, {len(refused)} refused by the config checks; {info['ran']} run now, {info['resumed']} "
             f"resumed from {info['out']}/runs.jsonl. Engine {info['engine']}, {info['jobs']} workers, "
             f"{info['wall_s']:.1f} s wall (per-run times: timings.csv).", "",
             "Metric: peak-to-peak tracking error in % of the reference's peak-to-peak over the steady-state "
             "window (the last whole reference cycles after loop.settle_time, `rig.analysis.stats`), against the encoder "
             "reading and against the simulator's true angle. Plots and tables: mean over the other axes and "
             "repeats, completed runs only (band: min–max).", ""]
    random_axes = set(spec.random.ranges)
    plotted = [a for a in spec.axes if a != SCHEME] + [a for a in spec.axes if a == SCHEME]
    for axis in plotted:
        png = f"plot_{_slug(axis)}.png"
        plot_axis(out_dir / png, axis, rows, axis in random_axes,
                  spec.random.ranges[axis].log if axis in random_axes else False)
        lines += [f"## {axis}", "", f"![{axis}]({png})", ""]
        if axis not in random_axes and axis != SCHEME:
            xs, schemes, stats = axis_table(axis, rows, "pp_true_pct")
            lines.append("| " + axis + " | " + " | ".join(f"{s} (pp vs true θ, %)" for s in schemes) + " |")
            lines.append("|---" * (len(schemes) + 1) + "|")
            for x in xs:
                cells = [f"{stats[(_key(x), s)][0]:.4f}" if (_key(x), s) in stats else "—" for s in schemes]
                lines.append(f"| {_fmt(x)} | " + " | ".join(cells) + " |")
            lines.append("")
    if plotted == [SCHEME]:        # only the scheme is swept
        lines += ["| scheme | pp vs encoder (%) | pp vs true θ (%) |", "|---|---|---|"]
        for r in rows:
            m = r["metrics"]
            lines.append(f"| {r['scheme']} | {_fmt(m['pp_encoder_pct'])} | {_fmt(m['pp_true_pct'])} |")
        lines.append("")
    for title, group in (("Refused by the config checks", refused), ("Stopped before the end", stopped)):
        if group:
            lines += [f"## {title}", ""]
            lines += [f"- {r['run_id']} {r['values']}: {r['metrics']['reason']}" for r in group[:50]]
            if len(group) > 50:
                lines.append(f"- … and {len(group) - 50} more (results.csv)")
            lines.append("")
    path = out_dir / "summary.md"
    write_text(path, "\n".join(lines), "--out", force=True)
    return path
