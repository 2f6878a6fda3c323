"""rig study: Fig. 3 to the paper's precision; every table computed from the configs."""
from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest

from rig.cli import main
from rig.commands.study import Report, section_fig3
from rig.config.load import load_config
from rig.study.closed_loop import StudySweep, design_gains, run_sweeps
from rig.sweep.spec import SweepSpec
from rig.analysis.margins import loop_margin
from rig.study.sensing_only import SensingOnlySetup, sensing_only_row
from rig.plant import PendulumParams
from tests.helpers import config_dir_copy


def _trunc(x: float, decimals: int) -> float:
    return math.trunc(x * 10 ** decimals) / 10 ** decimals


# ---------------------------------------------------------------- Fig. 3


def test_fig3_values_printed_to_the_papers_precision(capsys) -> None:
    rep = Report()
    section_fig3(load_config(), rep)
    text = capsys.readouterr().out
    z, f = rep.data["fig3"]["zoh"], rep.data["fig3"]["foh"]
    # ZOH 0.999993, -6e-3 rad; FOH 1.000065, -6e-7 rad (the paper truncates)
    assert f"{z['magnitude']:.6g}" == "0.999993" and "| 0.999993 |" in text
    assert _trunc(f["magnitude"], 6) == 1.000065
    assert f"{z['phase']:.6g}" == "-0.00628319" and "-0.00628319" in text
    assert _trunc(z["phase"], 3) == -0.006
    assert -7e-7 < f["phase"] < -6e-7
    assert z["phase"] / f["phase"] == pytest.approx(9500, rel=1e-3)     # "about 10^4 less"


# ---------------------------------------------------------------- Table 2


@pytest.fixture(scope="module")
def setup() -> SensingOnlySetup:
    return SensingOnlySetup.from_config(load_config())


def test_table2_zoh_is_count_plus_lag(setup: SensingOnlySetup) -> None:
    # discrete: pp = 1 count + 2 * A w T/2 (lag to the mid-hold instant); continuous adds the staircase
    r = sensing_only_row("zoh", setup)
    count, lag = 2 * math.pi / 4000, 0.1 * 4 * math.pi * 1e-3 / 2
    assert r.discrete_pp == pytest.approx((count + 2 * lag) / 0.2 * 100, rel=2e-3)
    assert r.continuous_pp == pytest.approx((count + 4 * lag) / 0.2 * 100, rel=2e-2)


def test_table2_follows_the_config(setup: SensingOnlySetup) -> None:
    base = {s: sensing_only_row(s, setup) for s in ("zoh", "zoh+filter", "foh+filter")}
    cut = setup.replace(sensing=dataclasses.replace(setup.sensing, filter_cutoff_hz=50.0))
    assert sensing_only_row("zoh", cut) == base["zoh"]                     # no filter in it
    for s in ("zoh+filter", "foh+filter"):
        assert sensing_only_row(s, cut).continuous_pp != pytest.approx(base[s].continuous_pp, rel=1e-3)
    angle = setup.replace(sensing=dataclasses.replace(setup.sensing, filter_input="angle", filter_cutoff_hz=50.0))
    assert sensing_only_row("zoh+filter", angle).continuous_pp > 5.0       # the 0.057 rad lag counted
    rnd = setup.replace(quantiser="round")
    assert sensing_only_row("zoh", rnd).continuous_pp != pytest.approx(base["zoh"].continuous_pp, rel=1e-4)
    fine = setup.replace(resolution=2 * math.pi / 40000)
    assert sensing_only_row("foh", fine).continuous_pp < 0.3 < sensing_only_row("foh", setup).continuous_pp


def test_table2_window_is_periodic(setup: SensingOnlySetup) -> None:
    # the sampled, quantised 2 Hz sine repeats every 500 samples: the settle time does not matter
    a = sensing_only_row("foh+filter", setup)
    b = sensing_only_row("foh+filter", setup.replace(settle_time=1.0))
    assert a.discrete_pp == pytest.approx(b.discrete_pp, rel=1e-9)


# ---------------------------------------------------------------- Table 3 / sweeps


SHORT = {"loop.settle_time": 1.0}


def test_table3_runs_follow_the_config() -> None:
    cfg = load_config()
    d = design_gains(cfg, 0.012)
    sweeps = [StudySweep("a", SweepSpec(2.0, SHORT, {"sensing.scheme": ["foh"]}), keep_error=True),
              StudySweep("b", SweepSpec(2.0, SHORT, {"controller.gains": [list(d.gains)], "sensing.scheme": ["foh"]})),
              StudySweep("c", SweepSpec(2.0, SHORT, {"sensing.velocity_source": ["angle"], "sensing.scheme": ["foh"]})),
              StudySweep("d", SweepSpec(2.0, SHORT, {"sensing.scheme": ["kalman"]}))]
    res = run_sweeps(None, sweeps, jobs=1)
    (_, a), (_, b), (_, c), (_, k) = (res[n][0] for n in "abcd")
    assert all(o.exit_code == 0 for o in (a, b, c, k))
    assert a.cycles == 2 and a.error_true is not None and len(a.error_true) == 1000
    assert b.error_true is None                                     # kept only where asked (Fig. 8)
    assert len({round(o.pp_true, 6) for o in (a, b, c)}) == 3      # each change moves the number
    assert c.pp_true > 2 * a.pp_true     # differentiating the angle feeds its lag back (1.45 V)
    assert k.pp_true < a.pp_true         # the model-based observer beats the FOH


def test_study_sweeps_refuse_a_point_before_any_run() -> None:
    bad = StudySweep("x", SweepSpec(2.0, SHORT, {"loop.period": [0.001, 0.004], "sensing.filter_cutoff_hz": [100.0, 200.0]}))
    with pytest.raises(ValueError, match="Nyquist"):
        run_sweeps(None, [bad], jobs=1)


def test_design_gains_matches_rig_gains_at_the_configured_weight() -> None:
    cfg = load_config()
    d = design_gains(cfg, cfg.control.controller.max_angle_error)
    assert d.gains == pytest.approx(cfg.control.controller.gains, abs=0.01)


# ---------------------------------------------------------------- margins


def test_margin_matches_continuous_approximation() -> None:
    # independent check: analogue plant, e^{-sT/2} for the hold, analogue dirty derivative
    p, k1, k2, T = PendulumParams(), 940.51, 23.028, 1e-3
    w = np.logspace(0, 3.4, 40000)
    s = 1j * w
    wv = 2 * math.pi * 40.0
    loop = p.gain / (s * s + p.damping * s + p.stiffness) * (k1 + k2 * s * wv / (s + wv)) * np.exp(-s * T / 2)
    i = int(np.argmin(np.abs(np.abs(loop) - 1)))
    pm_c = 180 + math.degrees(float(np.angle(loop[i])))
    m = loop_margin(p, T, (k1, k2), "zoh", 0.5, 200.0, 0.7071, 40.0)
    assert m.phase_margin_deg == pytest.approx(pm_c, abs=1.0)
    assert m.crossover_hz == pytest.approx(w[i] / (2 * math.pi), rel=0.02)


def test_margin_trends() -> None:
    p, T, k = PendulumParams(), 1e-3, (940.51, 23.028)
    pms = [loop_margin(p, T, k, "zoh+filter", 0.5, fc, 0.7071, 40.0).phase_margin_deg for fc in (25, 50, 200, 400)]
    assert pms == sorted(pms) and pms[0] < 0 < pms[1]                      # 25 Hz: unstable
    assert loop_margin(p, T, k, "foh", 0.5, 200, 0.7071, 40).phase_margin_deg > \
        loop_margin(p, T, k, "zoh", 0.5, 200, 0.7071, 40).phase_margin_deg  # the FOH's lead
    with pytest.raises(ValueError, match="linear"):
        loop_margin(p, T, k, "kalman", 0.5, 200, 0.7071, 40)


# ---------------------------------------------------------------- the command


def test_rig_study_end_to_end(tmp_path, capsys) -> None:
    d = config_dir_copy(tmp_path, control={"loop": {"duration": 1.5, "settle_time": 1.0}})
    out = tmp_path / "out"
    code = main(["study", "--config", str(d), "--out", str(out), "--no-sweeps", "--jobs", "2"])
    text = capsys.readouterr().out
    assert code == 0
    for name in ("fig3.png", "fig8.png", "study.md", "results.json"):
        assert (out / name).stat().st_size > 1000, name
    for heading in ("## Fig. 3", "## Table 2", "## Table 3", "## Fig. 8", "## Summary"):
        assert heading in text
    md = (out / "study.md").read_text()
    figures = re.findall(r"!\[[^]]*\]\(([^)]+)\)", md)        # embedded, not named as text
    assert "fig3.png" in figures and "fig8.png" in figures and all((out / f).is_file() for f in figures)
    res = json.loads((out / "results.json").read_text())
    assert set(res["table3"]) == {"zoh", "foh", "zoh+filter", "foh+filter", "edge", "kalman"}
    assert all(r["exit_code"] == 0 and r["cycles"] == 1 for r in res["table3"].values())
    assert 0.0 < res["fig8"]["foh"]["suppression"] < 1.0


def test_rig_study_rejects_a_sweep_shorter_than_the_settle_time(capsys) -> None:
    assert main(["study", "--sweep-duration", "1.0", "--out", "/nonexistent/x"]) == 2
    assert "sweep-duration" in capsys.readouterr().err
