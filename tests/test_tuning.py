"""Online tuning's rules (rig/control/tuning.py): the config's checks, stability, bumpless application."""
from __future__ import annotations

import math
import re
import socket
from multiprocessing.connection import Connection

import pytest

from rig import runner
from rig.config.load import load_config
from rig.sensing import FilteredSensing, VelocityConfig, VelocityEstimator, make_sensing
from rig.session.live import parse_address
from rig.control.tuning import (AMPLITUDE, FEEDBACK, FILTER_CUTOFF, FREQUENCY, GAINS, NEVER, VELOCITY_CUTOFF,
                        ParamChange, ScheduledChanges, TunableLaw, TuningError, TuningInbox, apply,
                        check_change, current_values, retuned)
from rig.analysis.stability import stability_problem


@pytest.fixture(scope="module")
def cfg():
    return load_config().replace(sensing={"scheme": "foh+filter"})


def check(cfg, name, value):
    return check_change(cfg.control, cfg.plant, cfg.layout, name, value)


def test_accepted_changes_come_back_as_the_configs_types(cfg):
    new, value = check(cfg, GAINS, [900, 20])          # JSON ints for whole floats
    assert value == (900.0, 20.0) and new.controller.gains == (900.0, 20.0)
    assert check(cfg, FILTER_CUTOFF, 150)[1] == 150.0
    assert check(cfg, FEEDBACK, False)[0].controller.feedback is False
    assert current_values(check(cfg, FREQUENCY, 3.0)[0])[FREQUENCY] == 3.0


@pytest.mark.parametrize("name, value, reason", [
    (GAINS, [-1.0, 23.0], "controller.gains[0]: must be >= 0, got -1.0"),
    (GAINS, [1.0], "must be two numbers"),
    (GAINS, [math.inf, 1.0], "finite"),
    (FEEDBACK, 1, "must be true or false"),
    (FILTER_CUTOFF, 0.0, "sensing.filter_cutoff_hz: must be >= 0.01, got 0.0"),
    (FILTER_CUTOFF, 600.0, "below the Nyquist frequency 500 Hz"),
    (VELOCITY_CUTOFF, "40", "must be a number"),
    (AMPLITUDE, 0.0, "trajectory.amplitude: must be > 0, got 0.0"),
    (AMPLITUDE, 0.6, "trajectory.amplitude: 0.6 rad reaches safety.angle_limit 0.5 rad"),
    (FREQUENCY, 500.0, "Nyquist"),
    ("loop.period", 0.002, "not a tunable parameter"),
])
def test_the_configs_rules_refuse_bad_values_with_the_field_named(cfg, name, value, reason):
    with pytest.raises(TuningError, match=re.escape(reason)):
        check(cfg, name, value)


def test_changes_that_destabilise_the_loop_are_refused(cfg):
    with pytest.raises(TuningError, match=r"closed loop is unstable: pole at \|z\|"):
        check(cfg, GAINS, [94051.0, 23.028])            # 100x the angle gain
    with pytest.raises(TuningError, match="closed loop is unstable"):
        check(cfg, FILTER_CUTOFF, 20.0)                  # docs: 25 Hz already unstable
    assert stability_problem(cfg) is None


@pytest.mark.parametrize("scheme", ["kalman", "edge", "zoh"])
def test_online_tuning_and_the_start_up_check_are_one_rule(scheme):
    """kalman and edge have a loop model (observer; the ZOH loop): a change the start-up check
    would run is accepted online, one it would refuse is refused with the same reason."""
    base = load_config().replace(sensing={"scheme": scheme})
    k1, k2 = base.control.controller.gains
    for gains in ([k1, k2], [k1 * 0.8, k2 * 1.1], [k1, k2 * 40.0], [k1 * 100.0, k2]):
        startup = stability_problem(base.replace(controller={"gains": gains}))
        if startup is None:
            assert check(base, GAINS, gains)[0].controller.gains == tuple(gains)
        else:
            with pytest.raises(TuningError, match=re.escape(startup[1].split(";")[0])):
                check(base, GAINS, gains)
    assert any(stability_problem(base.replace(controller={"gains": g})) for g in ([k1, k2 * 40.0], [k1 * 100.0, k2]))


def test_schemes_refuse_what_they_do_not_have():
    kal = load_config().replace(sensing={"scheme": "kalman"})
    with pytest.raises(TuningError, match="kalman estimates the velocity itself"):
        check(kal, VELOCITY_CUTOFF, 30.0)
    with pytest.raises(TuningError, match="has no low-pass"):
        check(load_config(), FILTER_CUTOFF, 100.0)      # foh
    assert check(kal, AMPLITUDE, 0.05)[1] == 0.05       # the reference needs no model


def test_frequency_change_is_phase_continuous():
    base = load_config().control.trajectory
    t = 1.2345
    new = retuned(base, t, frequency=3.0)
    assert new.at(t)[0] == pytest.approx(base.at(t)[0], abs=1e-12)
    assert new.at(t + 0.1)[0] == pytest.approx(0.1 * math.sin(2 * math.pi * (2.0 * t + 3.0 * 0.1)), abs=1e-12)
    again = retuned(new, t + 0.5, amplitude=0.05)
    assert again.frequency == 3.0 and again.at(t + 0.5)[0] == pytest.approx(0.5 * new.at(t + 0.5)[0], abs=1e-12)


def test_lowpass_retune_is_bumpless_and_the_gains_switch_with_feedback(cfg):
    s = make_sensing("foh+filter", 0.001, cfg.control.sensing.sensing_config())
    assert isinstance(s, FilteredSensing)
    s.reset(0.05, 0.05)
    for _ in range(500):
        y = s.update(0.05, 0.05)
    s.lowpass.retune(80.0)
    assert s.lowpass.cutoff_hz == 80.0
    assert s.update(0.05, 0.05) == pytest.approx(y, abs=1e-12)   # at rest: no step from the retune
    law = TunableLaw((1.0, 2.0), True, cfg.control.trajectory)
    ve = VelocityEstimator(0.001, VelocityConfig())
    assert apply(ParamChange(FEEDBACK, False), law, s, ve, 0.0) == (True, False) and law.k == (0.0, 0.0)
    assert apply(ParamChange(VELOCITY_CUTOFF, 20.0), law, s, ve, 0.0) == (40.0, 20.0) and ve.cutoff_hz == 20.0


def test_inboxes_hand_out_changes_at_tick_boundaries():
    sched = ScheduledChanges([(5, ParamChange(GAINS, (1.0, 2.0))), (5, ParamChange(FEEDBACK, False)),
                              (9, ParamChange(AMPLITUDE, 0.05))])
    assert sched.next_tick == 5 and sched.poll(4) == []
    assert [c.name for c in sched.poll(5)] == [GAINS, FEEDBACK] and sched.next_tick == 9
    assert [c.name for c in sched.poll(9)] == [AMPLITUDE] and sched.next_tick == NEVER
    a, b = socket.socketpair()
    inbox = TuningInbox(Connection(a.detach()))
    assert inbox.next_tick == NEVER and inbox.poll() == []
    sender = Connection(b.detach())
    sender.send(ParamChange(GAINS, (3.0, 4.0)))
    sender.close()                                       # EOF after it: the reader thread ends
    inbox._thread.join(30)
    assert inbox.next_tick == 0 and inbox.poll() == [ParamChange(GAINS, (3.0, 4.0))]
    assert inbox.next_tick == NEVER
    inbox.close()


def test_a_loop_retuned_to_its_own_values_runs_exactly_as_without():
    """Tuning on, changes that set what was already there: the same ticks, bit for bit."""
    import numpy as np
    from rig.control.loop import ControlLoop
    c = load_config().replace(loop={"clock": "sim", "duration": 0.5}, sensing={"scheme": "zoh+filter"})
    plain = runner.run(c).records
    same = [(100, ParamChange(GAINS, tuple(c.control.controller.gains))), (200, ParamChange(FEEDBACK, True)),
            (300, ParamChange(VELOCITY_CUTOFF, c.control.sensing.velocity_cutoff_hz))]
    with runner.rig_bus(c, None) as bus:
        result = ControlLoop(c, bus, tuning=ScheduledChanges(same)).run()
    assert [d["tick"] for _, kind, d in result.events if kind == "tune"] == [100, 200, 300]
    for name in ("theta_d", "sensed", "velocity", "v_a", "v_applied", "theta_true"):
        assert np.array_equal(plain[name], result.records[name], equal_nan=True), name


@pytest.mark.parametrize("text, expected", [("8765", ("127.0.0.1", 8765)), ("0.0.0.0:9000", ("0.0.0.0", 9000)),
                                            ("[::1]:8765", ("::1", 8765)), (":0", ("127.0.0.1", 0))])
def test_live_address(text, expected):
    assert parse_address(text) == expected


def test_live_address_errors():
    for bad in ("x", "host:70000", "host:"):
        with pytest.raises(ValueError, match="--live"):
            parse_address(bad)
