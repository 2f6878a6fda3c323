"""``rig study``: regenerate the paper's Fig. 3, Tables 2-3 and Fig. 8 from the model and configs.

Prints every table (markdown) and writes them with the PNGs and a JSON of the numbers to
``--out``.  Closed-loop numbers are lockstep runs of the full rig over CAN, planned and run as
sweeps (rig.sweep: one batched worker per core).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

from rig.config.load import RigConfig, load_config
from rig.sensing import registry as sensing_registry
from rig.analysis.spectrum import SpectrumComparison, compare_spectra
from rig.study import fig3, paper
from rig.config.overrides import flatten
from rig.study.closed_loop import RunOutcome, StudySweep, design_gains, run_sweeps
from rig.study.sensing_only import SensingOnlySetup, table2
from rig.sweep.spec import SweepSpec
from rig.commands.common import add_config_arguments
from rig.output import OutputTarget, check_folder, make_folder, write_text

FILTERED = ("zoh+filter", "foh+filter")     # the paper's filtered pair (its Fig. 7 and cutoff tables name them)
FILTER_CUTOFFS = (25.0, 50.0, 100.0, 200.0, 400.0)
VELOCITY_CUTOFFS = (10.0, 20.0, 40.0, 80.0)
MARGIN_FILTER_CUTOFFS = (25.0, 50.0, 100.0, 150.0, 200.0, 400.0)
ANGLE_ERRORS = (0.0015, 0.003, 0.006, 0.012)       # Bryson max angle error, rad
ENCODER_COUNTS = (4000, 8000, 16000, 40000, None)


# what a study folder holds (rig.output's check: an earlier study is replaced only with --force)
OUTPUTS = ("study.md", "results.json", "fig3.png", "fig8.png", "fig8_angle.png", "fig8_error.png")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument("-o", "--out", type=Path, default=Path("study"), metavar="DIR",
                   help="where to write study.md, results.json and the PNGs (default: ./study)")
    p.add_argument("--force", action="store_true", help="replace an earlier study in DIR")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="parallel lockstep runs (default: the CPU count)")
    p.add_argument("--sweep-duration", type=float, default=4.0, metavar="S",
                   help="seconds per closed-loop sweep run (default 4: settle_time + 4 cycles); "
                        "Table 3 runs use loop.duration")
    p.add_argument("--no-sweeps", action="store_true", help="skip the closed-loop sweeps")


def _cell(text: str) -> str:
    """A Markdown table cell: a literal | (as in |H|) escaped, or it would split the cell."""
    return text.replace("|", "\\|")


def _table(headers: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(map(_cell, headers)) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(map(_cell, r)) + " |" for r in rows]
    return "\n".join(out)


def _pct(x: float | None) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.4f}"


def _other(placement: str) -> str:
    return "error" if placement == "angle" else "angle"


class Report:
    def __init__(self) -> None:
        self.parts: list[str] = []
        self.data: dict[str, object] = {}

    def add(self, text: str) -> None:
        self.parts.append(text)
        print(text + "\n", flush=True)


# ---------------------------------------------------------------- Fig. 3

def section_fig3(cfg: RigConfig, rep: Report) -> list[fig3.HoldPoint]:
    T = cfg.control.loop.period
    f = cfg.control.trajectory.frequency
    pts = fig3.measured_points(T, tuple(sorted(set(fig3.marker_freqs(T)) | {f})), f)
    at = {p.kind: p for p in pts if p.f_hz == f}
    rows = []
    for kind in fig3.HOLDS:
        p, (pm, pp) = at[kind], paper.FIG3_2HZ[kind]
        rows.append([kind.upper(), f"{p.magnitude:.6g}", f"{p.magnitude:.9f}", f"{pm!r}",
                     f"{p.phase:.6g}", f"{pp!r}"])
    rep.add(f"## Fig. 3 — hold response at {f:g} Hz, T = {T * 1e3:g} ms (measured on rig.sensing's objects)\n\n"
            + _table(["hold", "|H| (6 s.f.)", "|H| (9 d.p.)", "paper |H|", "phase rad (6 s.f.)", "paper phase"],
                     rows)
            + f"\n\nFOH/ZOH phase ratio: {at['zoh'].phase / at['foh'].phase:.4g} (paper: \"about 10^4\").")
    rep.data["fig3"] = {k: {"magnitude": at[k].magnitude, "phase": at[k].phase} for k in fig3.HOLDS}
    return pts


# ---------------------------------------------------------------- Table 2

def section_table2(cfg: RigConfig, rep: Report) -> dict[str, tuple[float, float]]:
    s = SensingOnlySetup.from_config(cfg)
    placement = s.sensing.filter_input
    rows_main = table2(s, sensing_registry.names())
    alt = s.replace(sensing=dataclasses.replace(s.sensing, filter_input=_other(placement)))
    rows_alt = {r.scheme: r for r in table2(alt, FILTERED)}
    other_q = "round" if s.quantiser == "floor" else "floor"
    def flip(x: SensingOnlySetup) -> SensingOnlySetup:   # encoder and the rig's knowledge of it
        return x.replace(quantiser=other_q, sensing=dataclasses.replace(x.sensing, encoder_quantiser=other_q))
    rows_q = {r.scheme: r for r in table2(flip(s), sensing_registry.names())}
    rows_q_alt = {r.scheme: r for r in table2(flip(alt), FILTERED)}
    rows = []
    out: dict[str, tuple[float, float]] = {}
    for r in rows_main:
        ref = paper.TABLE2.get(r.scheme)
        label = r.scheme + (f" (filter on {placement})" if r.scheme in FILTERED else "")
        q = rows_q[r.scheme]
        rows.append([label, _pct(r.discrete_pp), _pct(r.continuous_pp), _pct(q.discrete_pp), _pct(q.continuous_pp),
                     _pct(ref)])
        out[r.scheme] = (r.discrete_pp, r.continuous_pp)
    for name in FILTERED:
        a, q = rows_alt[name], rows_q_alt[name]
        rows.append([f"{name} (filter on {_other(placement)})", _pct(a.discrete_pp), _pct(a.continuous_pp),
                     _pct(q.discrete_pp), _pct(q.continuous_pp), _pct(paper.TABLE2[name])])
    rep.add(f"## Table 2 — sensing only, peak-to-peak error in % of {2 * s.amplitude:g} rad\n\n"
            f"Reference {s.amplitude:g}·sin(2π·{s.frequency:g}·t), {cfg.layout.counts_per_rev} counts/rev "
            f"({s.quantiser} quantiser), filter {s.sensing.filter_cutoff_hz:g} Hz ζ = {s.sensing.filter_damping:g}, "
            f"lead {s.sensing.foh_lead:g} T. *discrete*: the scheme's output at each tick against the reference at "
            f"t_k + {s.ref_offset:g} T (what the controller compares); *continuous*: the continuous reconstruction "
            f"(analogue filter) against the sine on a {20}-point grid per period (the paper's Fig. 7 reading).\n\n"
            + _table(["scheme", "discrete", "continuous", f"discrete ({other_q})", f"continuous ({other_q})",
                      "paper Table 2"], rows)
            + f"\n\n(*{other_q}*: the encoder quantises the other way, edge/kalman told so; for them the convention "
              f"is a constant half-count shift, invisible in a peak-to-peak figure.)")
    rep.data["table2"] = {k: {"discrete": v[0], "continuous": v[1]} for k, v in out.items()}
    rep.data["table2_alt_placement"] = {k: {"discrete": v.discrete_pp, "continuous": v.continuous_pp}
                                        for k, v in rows_alt.items()}

    # where the FOH's advantage goes: encoder resolution
    res_rows = []
    for counts in ENCODER_COUNTS:
        sr = s.replace(resolution=None if counts is None else 2.0 * math.pi / counts)
        r = {x.scheme: x for x in table2(sr, ("zoh", "foh"))}
        res_rows.append([("none (unquantised)" if counts is None else str(counts)),
                         f"{(s.amplitude * 2 * math.pi * s.frequency * s.period) / (sr.resolution or math.inf):.2f}",
                         _pct(r["zoh"].discrete_pp), _pct(r["foh"].discrete_pp),
                         _pct(r["zoh"].continuous_pp), _pct(r["foh"].continuous_pp)])
    rep.add("### Table 2 against encoder resolution (ZOH, FOH)\n\n"
            + _table(["counts/rev", "peak motion per sample (counts)", "ZOH discrete", "FOH discrete",
                      "ZOH continuous", "FOH continuous"], res_rows))

    # filter cutoff, both placements
    cut_rows = []
    for fc in FILTER_CUTOFFS:
        row = [f"{fc:g}"]
        for pl in ("angle", "error"):
            sp = s.replace(sensing=dataclasses.replace(s.sensing, filter_cutoff_hz=fc, filter_input=pl))
            r = {x.scheme: x for x in table2(sp, FILTERED)}
            row += [_pct(r["zoh+filter"].continuous_pp), _pct(r["foh+filter"].continuous_pp)]
        cut_rows.append(row)
    rep.add("### Table 2 against filter cutoff (continuous reading)\n\n"
            + _table(["cutoff Hz", "ZOH+F on angle", "FOH+F on angle", "ZOH+F on error", "FOH+F on error"],
                     cut_rows))
    return out


# ---------------------------------------------------------------- Table 3 and Fig. 8

def _placement_overrides(placement: str) -> dict[str, dict[str, object]]:
    return {"sensing": {"filter_input": placement, "velocity_source": placement}}


def section_table3(cfg: RigConfig, outcomes: dict[str, RunOutcome], alt: dict[str, RunOutcome],
                   rep: Report) -> None:
    c = cfg.control
    here = (c.sensing.filter_input, c.sensing.velocity_source)
    other = _other(c.sensing.filter_input)
    rows = []
    for scheme in sensing_registry.names():
        o, a = outcomes[scheme], alt[scheme]
        rows.append([scheme, _pct(o.pp_true), _pct(o.pp_encoder), str(o.clamped_steady), f"{o.peak_feedback_v:.2f}",
                     _pct(a.pp_true), _pct(a.pp_encoder), _pct(paper.TABLE3.get(scheme)),
                     _pct(paper.TABLE4.get(scheme))])
        if o.exit_code or a.exit_code:
            rows[-1][0] += f" (run ended: {o.reason if o.exit_code else a.reason})"
    o0 = outcomes[sensing_registry.names()[0]]
    rep.add(f"## Table 3 — closed loop, lockstep runs of the full rig over CAN, pp error in % of "
            f"{2 * c.trajectory.amplitude:g} rad\n\n"
            f"{c.loop.duration:g} s per run, steady state = last {o0.cycles} whole cycles after {c.loop.settle_time:g} s. "
            f"K = [{c.controller.gains[0]:g}, {c.controller.gains[1]:g}], filter {c.sensing.filter_cutoff_hz:g} Hz, "
            f"velocity {c.sensing.velocity_cutoff_hz:g} Hz. Columns 2-5: this config (filter on {here[0]}, "
            f"velocity from {here[1]}); 6-7: filter and differentiator both on the {other}"
            f"{' (the paper Fig. 5 placement)' if other == 'angle' else ''}. *clamp*: ticks at the "
            f"{c.safety.voltage_limit:g} V limit in the window; *|u| max*: largest feedback voltage |V_a − V_d|.\n\n"
            + _table(["scheme", "vs true θ", "vs encoder", "clamp", "|u| max V", f"vs true ({other})",
                      f"vs encoder ({other})", "paper Table 3 (sim)", "paper Table 4 (exp)"], rows))
    rep.data["table3"] = {s: dataclasses.asdict(outcomes[s]) | {"error_true": None} for s in sensing_registry.names()}
    rep.data["table3_alt_placement"] = {s: dataclasses.asdict(alt[s]) | {"error_true": None} for s in sensing_registry.names()}


def _fig8_rows(cfg: RigConfig, outcomes: dict[str, RunOutcome]) -> dict[str, SpectrumComparison]:
    T, f = cfg.control.loop.period, cfg.control.trajectory.frequency
    ref = outcomes["zoh"].error_true
    if ref is None:
        return {}
    return {s: compare_spectra(o.error_true, ref, T, f) for s, o in outcomes.items()
            if s != "zoh" and o.error_true is not None and len(o.error_true) == len(ref)}


def section_fig8(cfg: RigConfig, outcomes: dict[str, RunOutcome], alt: dict[str, RunOutcome], rep: Report,
                 out_dir: Path, target: OutputTarget | None = None) -> None:
    from rig.study.figures import fig8_png
    T, f = cfg.control.loop.period, cfg.control.trajectory.frequency
    comps, comps_alt = _fig8_rows(cfg, outcomes), _fig8_rows(cfg, alt)
    if not comps:
        rep.add("## Fig. 8 — skipped: the ZOH run has no complete steady-state window")
        return
    n = len(outcomes["zoh"].error_true)
    k = int(round(f * n * T))
    other = _other(cfg.control.sensing.filter_input)
    ref_at = f"{next(iter(comps.values())).reference_percent[k]:.1f}"
    ref_alt_at = f"{next(iter(comps_alt.values())).reference_percent[k]:.1f}" if comps_alt else "—"
    rows = [["zoh", ref_at, "—", ref_alt_at, "—", "—"]]
    for s, c in comps.items():
        a = comps_alt.get(s)
        rows.append([s, f"{c.percent[k]:.1f}", f"{c.suppression * 100:.1f}",
                     f"{a.percent[k]:.1f}" if a else "—", f"{a.suppression * 100:.1f}" if a else "—",
                     f"{paper.FIG8_SUPPRESSION_2HZ * 100:.0f}" if s == "foh" else "—"])
    here = cfg.control.sensing.filter_input
    where = {"angle": "on the angle (the paper's Fig. 5 placement)", "error": "on the tracking error"}
    fig8_png(out_dir / "fig8.png", {s: comps[s] for s in ("foh", "kalman", "edge") if s in comps}, "zoh",
             f"Fig. 8: DFT of the steady-state error vs true θ — this config:\nfilter and differentiator {where[here]}",
             target=target)
    if comps_alt:
        fig8_png(out_dir / f"fig8_{other}.png", {s: comps_alt[s] for s in ("foh",) if s in comps_alt}, "zoh",
                 f"Fig. 8: DFT of the steady-state error vs true θ — the other placement:\n"
                 f"filter and differentiator {where[other]}", target=target)
    rep.add(f"## Fig. 8 — DFT of the steady-state closed-loop error (vs true θ), {n} samples = "
            f"{n * T * f:.0f} whole cycles, mean removed, normalised to the ZOH maximum\n\n"
            + _table(["scheme", f"{f:g} Hz (% of ZOH max)", "suppression vs ZOH (%)",
                      f"{f:g} Hz ({other} placement)", f"suppression ({other} placement)", "paper (%)"], rows)
            + "\n\n![Fig. 8: this config](fig8.png)" + (f"\n\n![Fig. 8: the {other} placement](fig8_{other}.png)"
                                                        if comps_alt else ""))
    rep.data["fig8"] = {s: {"suppression": c.suppression, "percent_at_f": float(c.percent[k])} for s, c in comps.items()}
    rep.data["fig8_alt_placement"] = {s: {"suppression": c.suppression, "percent_at_f": float(c.percent[k])}
                                      for s, c in comps_alt.items()}


# ---------------------------------------------------------------- phase margins

def section_margins(cfg: RigConfig, rep: Report) -> None:
    from rig.analysis.margins import loop_margin
    c = cfg.control
    sc = c.sensing

    def pm(scheme: str, fc: float, vc: float, gains: tuple[float, float] = c.controller.gains) -> str:
        m = loop_margin(cfg.plant, c.loop.period, tuple(gains), scheme, sc.foh_lead, fc, sc.filter_damping, vc)
        return f"{m.phase_margin_deg:.1f}°" + (" (unstable)" if m.phase_margin_deg <= 0 else "")

    rows = [[f"{vc:g}", pm("zoh", sc.filter_cutoff_hz, vc), pm("foh", sc.filter_cutoff_hz, vc),
             f"{_count_spike(cfg, vc):.1f}"] for vc in VELOCITY_CUTOFFS]
    rep.add("## Loop phase margin (sampled linear model of the rig's loop, `rig.analysis.margins`)\n\n"
            f"K = [{c.controller.gains[0]:g}, {c.controller.gains[1]:g}]. Against the velocity cutoff (no filter), "
            "with the feedback spike a single count step causes through K2:\n\n"
            + _table(["velocity cutoff Hz", "ZOH", "FOH", "count-step spike V (FOH: ×1.5)"], rows))
    rows = [[f"{fc:g}", pm("zoh+filter", fc, sc.velocity_cutoff_hz), pm("foh+filter", fc, sc.velocity_cutoff_hz)]
            for fc in MARGIN_FILTER_CUTOFFS]
    rep.add(f"Against the filter cutoff (velocity {sc.velocity_cutoff_hz:g} Hz; unfiltered: ZOH "
            f"{pm('zoh', sc.filter_cutoff_hz, sc.velocity_cutoff_hz)}, FOH {pm('foh', sc.filter_cutoff_hz, sc.velocity_cutoff_hz)}):\n\n"
            + _table(["filter cutoff Hz", "ZOH+filter", "FOH+filter"], rows))


# ---------------------------------------------------------------- sweeps

def sweep_specs(cfg: RigConfig, duration: float) -> tuple[list[StudySweep], dict[str, object]]:
    """The closed-loop sweeps, as sweep grids (rig.sweep plans and runs them)."""
    designs = [design_gains(cfg, a) for a in ANGLE_ERRORS]
    sweeps = [
        StudySweep("fc", SweepSpec(duration=duration, grid={"sensing.filter_cutoff_hz": list(FILTER_CUTOFFS),
                                                           "sensing.scheme": list(FILTERED)})),
        StudySweep("vc", SweepSpec(duration=duration, grid={"sensing.velocity_cutoff_hz": list(VELOCITY_CUTOFFS),
                                                           "sensing.velocity_source": ["angle", "error"],
                                                           "sensing.scheme": ["zoh", "foh"]})),
        StudySweep("K", SweepSpec(duration=duration, grid={"controller.gains": [list(d.gains) for d in designs],
                                                          "sensing.scheme": ["zoh", "foh", "kalman"]})),
    ]
    return sweeps, {"designs": designs}


def _sweep_label(name: str, v: dict[str, object]) -> str:
    if name == "fc":
        return f"fc={v['sensing.filter_cutoff_hz']:g}"
    if name == "vc":
        return f"vc={v['sensing.velocity_cutoff_hz']:g}/{v['sensing.velocity_source']}"
    return f"K={tuple(v['controller.gains'])}"


def section_sweeps(cfg: RigConfig, res: dict[str, list[tuple[dict, RunOutcome]]], meta: dict, duration: float,
                   rep: Report) -> None:
    fc_by = {(v["sensing.filter_cutoff_hz"], v["sensing.scheme"]): o for v, o in res["fc"]}
    vc_by = {(v["sensing.velocity_cutoff_hz"], v["sensing.velocity_source"], v["sensing.scheme"]): o
             for v, o in res["vc"]}
    k_by = {(tuple(v["controller.gains"]), v["sensing.scheme"]): o for v, o in res["K"]}
    cell = lambda o: f"{o.pp_true:.3f} / {o.clamped_steady}" if o.exit_code == 0 else f"stopped: {o.reason}"  # noqa: E731
    c = cfg.control
    note = (f"Each run {duration:g} s (steady state after {c.loop.settle_time:g} s); cells: pp error vs true θ (%) / "
            f"ticks at the voltage limit in the window.")
    rows = [[f"{fc:g}"] + [cell(fc_by[(fc, s)]) for s in FILTERED] for fc in FILTER_CUTOFFS]
    rep.add(f"## Sweep: filter cutoff (closed loop, filter on {c.sensing.filter_input})\n\n{note}\n\n"
            + _table(["cutoff Hz", "ZOH+filter", "FOH+filter"], rows))
    rows = [[f"{vc:g}"] + [cell(vc_by[(vc, pl, s)]) for pl in ("angle", "error") for s in ("zoh", "foh")]
            for vc in VELOCITY_CUTOFFS]
    k2 = c.controller.gains[1]
    rows_hdr = ["velocity cutoff Hz", "ZOH, from angle", "FOH, from angle", "ZOH, from error", "FOH, from error"]
    rep.add(f"## Sweep: velocity estimate (dirty-derivative cutoff, and what it differentiates)\n\n{note} "
            f"A single count step moves the estimate by b0·Δ ≈ (2ω_c/(2+ω_c T))·Δ; times K2 = {k2:g} V·s/rad that is "
            + ", ".join(f"{_count_spike(cfg, vc):.1f} V at {vc:g} Hz" for vc in VELOCITY_CUTOFFS) + ".\n\n"
            + _table(rows_hdr, rows))
    from rig.analysis.margins import loop_margin
    rows = []
    sc = c.sensing
    for d in meta["designs"]:
        p = d.poles[0]
        m = loop_margin(cfg.plant, c.loop.period, d.gains, "zoh", sc.foh_lead, sc.filter_cutoff_hz,
                        sc.filter_damping, sc.velocity_cutoff_hz)
        rows.append([f"{d.max_angle_error * 1e3:g}", f"[{d.gains[0]:g}, {d.gains[1]:g}]",
                     f"{p.real:.1f} ± {abs(p.imag):.1f}j", f"{m.phase_margin_deg:.1f}°"]
                    + [cell(k_by[(tuple(d.gains), s)]) for s in ("zoh", "foh", "kalman")])
    rep.add("## Sweep: gains (`rig gains` with another Bryson max angle error)\n\n" + note + "\n\n"
            + _table(["max angle error mrad", "K", "design poles 1/s", "ZOH loop PM", "ZOH", "FOH", "kalman"], rows))
    rep.data["sweeps"] = [{"label": _sweep_label(name, v), "scheme": o.scheme, "pp_true": o.pp_true,
                           "clamped": o.clamped_steady, "exit_code": o.exit_code}
                          for name in ("fc", "vc", "K") for v, o in res[name]]


def _count_spike(cfg: RigConfig, fc: float) -> float:
    T = cfg.control.loop.period
    wa = 2.0 / T * math.tan(math.pi * fc * T)
    b0 = 2.0 * wa / (2.0 + wa * T)
    return cfg.control.controller.gains[1] * b0 * cfg.layout.rad_per_count


# ---------------------------------------------------------------- summary

def section_summary(cfg: RigConfig, t2: dict[str, tuple[float, float]], t3: dict[str, RunOutcome],
                    alt: dict[str, RunOutcome], rep: Report) -> None:
    c = cfg.control
    other = _other(c.sensing.filter_input)
    rows = []
    for s in sensing_registry.names():
        rows.append([s, _pct(t2[s][1]), _pct(t2[s][0]), _pct(paper.TABLE2.get(s)), _pct(t3[s].pp_true),
                     _pct(alt[s].pp_true), _pct(paper.TABLE3.get(s))])
    rep.add("## Summary — Table 2 and Table 3 beside the paper's (pp error, % of reference pp)\n\n"
            + _table(["scheme", "T2 continuous", "T2 discrete", "paper T2", "T3 vs true θ",
                      f"T3 vs true θ ({other} placement)", "paper T3"], rows))


def main(args: argparse.Namespace) -> int:
    from rig.cli import UserError
    from rig.study.figures import fig3_png
    t_start = time.perf_counter()
    # the paper's experiment starts from rest at t = 0 on the simulator: no bring-up direction
    # check (a bench's safety step, which would start every run from its doublet's after-swing)
    cfg = load_config(args.config).replace(direction_check={"enabled": False})
    if args.sweep_duration <= cfg.control.loop.settle_time:
        raise UserError(f"--sweep-duration must exceed loop.settle_time ({cfg.control.loop.settle_time:g} s)")
    out_dir: Path = args.out
    check_folder(out_dir, "--out", OUTPUTS, args.force)       # before the work, not after
    target = OutputTarget("--out", args.force)
    make_folder(out_dir)
    rep = Report()
    if cfg.control.sensing.encoder_quantiser != cfg.sim.quantiser:
        rep.add(f"note: control.yaml sensing.encoder_quantiser ({cfg.control.sensing.encoder_quantiser}) differs from "
                f"sim.yaml quantiser ({cfg.sim.quantiser}): edge/kalman assume the wrong count convention")

    pts = section_fig3(cfg, rep)
    fig3_png(out_dir / "fig3.png", cfg.control.loop.period, pts, cfg.control.trajectory.frequency, target)
    rep.add("![Fig. 3: ZOH and FOH hold response](fig3.png)")
    t2 = section_table2(cfg, rep)
    section_margins(cfg, rep)

    dur = cfg.control.loop.duration
    here = cfg.control.sensing.filter_input
    schemes = {"sensing.scheme": list(sensing_registry.names())}
    table3 = [StudySweep("table3", SweepSpec(duration=dur, grid=schemes), keep_error=True),
              StudySweep("table3_alt", SweepSpec(duration=dur, fixed=flatten(_placement_overrides(_other(here))),
                                                 grid=schemes), keep_error=True)]
    sweep, meta = ([], {}) if args.no_sweeps else sweep_specs(cfg, args.sweep_duration)
    try:
        res = run_sweeps(args.config, table3 + sweep, args.jobs)
    except ValueError as exc:
        raise UserError(f"study: {exc}") from None
    t3 = {o.scheme: dataclasses.replace(o, label=o.scheme) for _, o in res["table3"]}
    alt = {o.scheme: dataclasses.replace(o, label=f"{o.scheme}/alt") for _, o in res["table3_alt"]}
    section_table3(cfg, t3, alt, rep)
    section_fig8(cfg, t3, alt, rep, out_dir, target)
    if sweep:
        section_sweeps(cfg, res, meta, args.sweep_duration, rep)
    section_summary(cfg, t2, t3, alt, rep)
    n_runs = sum(len(v) for v in res.values())
    rep.add(f"rig study: {n_runs} lockstep runs, {time.perf_counter() - t_start:.1f} s wall; "
            f"written {out_dir / 'study.md'}, {out_dir / 'results.json'}")
    write_text(out_dir / "study.md", "# rig study\n\n" + "\n\n".join(rep.parts) + "\n", "--out", args.force)
    write_text(out_dir / "results.json", json.dumps(rep.data, indent=1, default=_json_default), "--out", args.force)
    return 0 if all(o.exit_code == 0 for o in (*t3.values(), *alt.values())) else 1


def _json_default(o: object) -> object:
    if isinstance(o, complex):
        return [o.real, o.imag]
    if dataclasses.is_dataclass(o):
        return dataclasses.asdict(o)  # type: ignore[arg-type]
    if hasattr(o, "tolist"):
        return o.tolist()
    return str(o)

