"""The 1 kHz loop through the CAN bus: lockstep (deterministic) and one real-time run."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rig import runner
from rig.control.loop import EXIT_OK
from rig.sensing import SCHEMES
from rig.analysis.stats import steady_state
from tests.helpers import lockstep_config


def pp_percent(result, cfg) -> float:
    c = cfg.control
    return steady_state(result.records, c.loop.settle_time, c.trajectory.frequency, c.loop.period,
                        c.trajectory.amplitude).encoder.pp_percent


@pytest.mark.parametrize("scheme", SCHEMES)
def test_lockstep_run_of_each_scheme_completes(scheme: str) -> None:
    cfg = lockstep_config(duration=3.0, scheme=scheme)
    result = runner.run(cfg)
    assert result.exit_code == EXIT_OK, result.reason
    assert result.counters.ticks == 3000
    assert result.counters.missed_samples == 0 and result.counters.stale_samples == 0
    rec = result.records
    assert np.all(np.isfinite(rec["theta_raw"])) and np.all(np.isfinite(rec["theta_true"][:-1]))
    # the encoder reading is the true angle quantised (floor) to 0.09°
    q = np.radians(0.09)
    assert np.all(rec["theta_true"][:-1] - rec["theta_raw"][:-1] >= -1e-9)
    assert np.all(rec["theta_true"][:-1] - rec["theta_raw"][:-1] < q + 1e-6)
    pp = pp_percent(result, cfg)
    # closed loop tracks: error well inside the 0.2 rad reference swing, yet never below the count size
    assert 0.5 < pp < 20.0


def test_lockstep_is_deterministic() -> None:
    cfg = lockstep_config(duration=1.0, scheme="foh+filter")
    a, b = runner.run(cfg).records, runner.run(cfg).records
    for name in ("theta_raw", "theta_true", "sensed", "v_a", "v_applied"):
        assert np.array_equal(a[name], b[name], equal_nan=True), name


def test_foh_beats_zoh_in_lockstep() -> None:
    # FOH removes ZOH's half-period lag (Fig. 3); against the true angle it tracks better.
    res = {}
    for scheme in ("zoh", "foh"):
        cfg = lockstep_config(duration=4.0, scheme=scheme)
        r = runner.run(cfg)
        res[scheme] = steady_state(r.records, 2.0, 2.0, 1e-3, 0.1).true.rms
    assert res["foh"] < res["zoh"]


def test_feedforward_alone_with_ideal_sensor_tracks_eq7() -> None:
    """No feedback, plant started on the reference: V_d (eq. 9) alone reproduces θ_d.

    The 'ideal sensor' is the simulator's unquantised truth frame; the only error left is
    the amplifier's 1 mV command resolution and the 1 kHz hold of V_d (evaluated mid-hold).
    """
    from rig.config.load import load_config
    cfg = load_config()
    w = 2 * math.pi * cfg.control.trajectory.frequency
    # (the plant starts moving, on the reference: no bring-up direction check, which wants it still)
    cfg = cfg.replace(loop={"clock": "sim", "duration": 2.0}, controller={"feedback": False},
                      direction_check={"enabled": False})
    import dataclasses
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, initial_velocity=0.1 * w))
    rec = runner.run(cfg).records
    err = (rec["theta_d"] - rec["theta_true"])[:-1]
    assert np.max(np.abs(err)) / 0.2 * 100 < 0.01      # < 0.01 % of the 0.2 rad swing
    # ... whereas evaluating V_d at the sample instant lags by half a period
    cfg2 = cfg.replace(controller={"feedforward_at": "sample"})
    rec2 = runner.run(cfg2).records
    err2 = (rec2["theta_d"] - rec2["theta_true"])[:-1]
    assert np.max(np.abs(err2)) > 10 * np.max(np.abs(err))


def test_angle_limit_stops_and_disables() -> None:
    cfg = lockstep_config(duration=2.0).replace(safety={"angle_limit": 0.05})
    result = runner.run(cfg)
    assert result.exit_code != EXIT_OK
    assert "angle limit" in result.reason
    assert result.counters.ticks < 2000


def test_realtime_run_reports_timing() -> None:
    """A short wall-clock run completes and fills the timing columns (not asserting speed)."""
    from rig.config.load import load_config
    from rig.analysis.summary import format_summary
    import dataclasses
    # feed-forward only and no encoder-loss stop: with feedback on, late ticks on a loaded machine
    # (load 16) swung the pendulum into the angle limit; the timing columns are this test's row
    cfg = load_config().replace(loop={"clock": "real", "duration": 1.0, "max_missed_in_row": 1000},
                                controller={"feedback": False})
    # the embedded device's master watchdog (20 ms) is real too: a loaded machine that stalls this
    # process longer trips it, as it would a drive's. Not this test's row (test_drive_safety has it).
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, master_timeout_ms=1000.0))
    result = runner.run(cfg)
    assert result.exit_code == EXIT_OK, result.reason
    assert result.counters.ticks == 1000
    rec = result.records
    assert np.all(np.isfinite(rec["lateness"])) and np.all(rec["lateness"] >= 0)
    assert np.all(rec["latency"] > 0)
    assert np.sum(np.isfinite(rec["theta_raw"])) > 500
    text = format_summary(result, cfg)
    assert "period jitter p50" in text and "SYNC→command" in text and "missed deadlines" in text
