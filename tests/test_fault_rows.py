"""Each row of docs/faults.md: the fault, and what the rig must do about it.

Lockstep (inline device on a closed in-process wire, deterministic) wherever the fault is not about time; real time for the
master watchdog, encoder latency/jitter and overruns.
"""
from __future__ import annotations

import errno
import math
import os
import signal
import threading
import time

import can
import numpy as np
import pytest

from rig.drivers.canopen_ids import EMCY_MASTER_LOST, NMT_START
from rig.drivers.profiles.rig_nodes.protocol import load_layout
from rig import runner
from rig.config.load import load_config
from rig.control.loop import EXIT_FAULT, EXIT_OK, ControlLoop
from rig.analysis.summary import format_summary
from rig.sim_device.runner import DeviceRunner, device_filters
from tests.fault_helpers import (FailingBus, InjectingBus, RecordingSink, StallingBus, assert_stopped_safely,
                                 direct_bus, kill_rig_and_watch, run_loop, with_faults)
from tests.helpers import lockstep_config


def realtime_cfg(**loop: object):
    """A real-clock run whose other safety stops do not fire on a busy test machine: the test is
    about one fault; the encoder-loss stop and the master watchdog have tests of their own."""
    import dataclasses
    cfg = load_config().replace(loop={"clock": "real", "duration": 0.6, "max_missed_in_row": 100, **loop},
                                direction_check={"enabled": False})   # the faults are timed from the loop's start
    return dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, master_timeout_ms=1000.0))


# -- encoder frame missing at a tick --------------------------------------------------------------

def test_missing_encoder_frame_is_extrapolated_counted_and_logged() -> None:
    cfg = with_faults(lockstep_config(3.0, "zoh"), drop_tx_rate=0.03, tx_frames=("encoder_position",), seed=1)
    bus = direct_bus(cfg)
    result, sink = run_loop(cfg, bus)
    assert result.exit_code == EXIT_OK, result.reason
    lost = bus.device.faults.dropped_tx["encoder_position"]
    assert lost > 30
    c = result.counters
    assert c.missed_samples == lost and c.stale_samples == 0
    assert len(sink.kinds("encoder_missing")) == lost
    rec = result.records
    missed = np.flatnonzero(rec["missed"])
    assert len(missed) == lost and np.all(np.isnan(rec["theta_raw"][missed]))
    # documented behaviour: the linear extrapolation of the last two angles (ZOH passes it through)
    raw = rec["theta_raw"]
    single = [k for k in missed if k >= 2 and not rec["missed"][k - 1] and not rec["missed"][k - 2]]
    assert len(single) > 20
    for k in single:
        assert rec["sensed"][k] == pytest.approx(2 * raw[k - 1] - raw[k - 2], abs=1e-12)
    assert "frames lost %d" % lost in format_summary(result, cfg)


def test_encoder_silent_stops_safely_after_max_missed_in_row() -> None:
    cfg = with_faults(lockstep_config(3.0).replace(loop={"max_missed_in_row": 5}), stall_after_s=1.0)
    bus = direct_bus(cfg)
    result, sink = run_loop(cfg, bus)
    assert result.exit_code == EXIT_FAULT
    assert result.reason == "encoder silent for 5 ticks in a row (max_missed_in_row=5)"
    assert result.counters.ticks == 1005          # ticks 1000..1004 had no answer
    assert_stopped_safely(cfg, sink, result)
    assert bus.device.applied == 0.0 and not bus.device.amp_enabled   # the stalled device still obeyed


def test_lockstep_encoder_latency_makes_late_answers_stale_then_stops() -> None:
    cfg = with_faults(lockstep_config(1.0), encoder_latency_s=0.0025)
    result, sink = run_loop(cfg, direct_bus(cfg))
    c = result.counters
    # the answers do come, 3 ticks late: the stop says late, not silent
    assert result.exit_code == EXIT_FAULT and "encoder answers late: 10 ticks in a row" in result.reason
    assert c.ticks == 10 and c.missed_samples == 10 and c.stale_samples == 7   # answers 3 ticks late
    assert_stopped_safely(cfg, sink, result)


def test_realtime_encoder_latency_and_jitter_counted_never_block_other_frames() -> None:
    """Real clock: answers 0.2–0.6 ms later than usual against a 0.6 ms encoder timeout. Some
    make it, some come too late: a missing sample at their tick, a stale one when they arrive,
    never used; the amplifier's status keeps flowing meanwhile (the delay is a timer, not a
    sleep). A busy test machine may end such a run early by a safety stop: that is allowed
    here (the stops have their own tests), a crash or an uncounted late answer is not.

    Feed-forward only: with feedback on samples that a loaded machine makes late, the loop could
    swing into the angle limit within a few ticks, which is not this row. That the status keeps
    flowing is counted in frames received per SYNC sent: which tick's column a status lands in
    depends on how late the loop itself runs, i.e. on the machine's load."""
    cfg = with_faults(realtime_cfg(duration=0.5), encoder_latency_s=0.0002, encoder_jitter_s=0.0004, seed=5)
    cfg = cfg.replace(controller={"feedback": False})
    sink = RecordingSink()
    result = runner.run(cfg, sink=sink)
    c = result.counters
    info = (result.reason, c.ticks, c.missed_samples, c.stale_samples)
    assert result.exit_code in (EXIT_OK, EXIT_FAULT) and result.shutdown_ok, info
    assert c.ticks >= 20, info
    assert c.missed_samples >= c.stale_samples >= 1, info       # each late answer: one miss, then stale
    assert c.missed_samples < c.ticks, info                     # and some answers were in time
    lay = cfg.layout
    syncs = sum(m.arbitration_id == lay.sync.cob_id for m in sink.tx)
    statuses = sum(m.arbitration_id == lay.amplifier_status.cob_id for m in sink.rx)
    assert syncs == c.ticks and statuses >= 0.8 * syncs, (info, syncs, statuses)


# -- rig killed (SIGKILL): the amplifier's master watchdog ------------------------------------------

def test_default_master_timeout_is_at_most_20_ms() -> None:
    assert load_layout().spec.amplifier_master_timeout_ms <= 20
    assert load_config().sim.master_timeout_ms is None          # sim.yaml defers to can.yaml


def test_killed_rig_amplifier_drops_to_zero_and_sends_emcy() -> None:
    """Real clock, in-process: the rig's bus freezes mid-run as if its process were SIGKILLed.

    A 1 s watchdog rather than the default 20 ms: at load 18 on 2 cores the rig's thread was
    seen starved of the CPU for over 50 ms before the kill, and the watchdog then rightly cut the
    drive early (a precondition of this row failed, not the row). What the row proves does not
    depend on the timeout's size; benchmarks/measure_master_lost.py measures the default's figure."""
    timeout = 1.0
    got = kill_rig_and_watch(timeout * 1e3)
    assert got.ticks_before_kill >= 100
    assert got.applied == 0.0 and got.t_zero is not None
    assert got.emcy_code == EMCY_MASTER_LOST, "no EMCY 0x8130 within 11 s of the kill"
    # never before the timeout after the last master frame, and the last one came before the kill;
    # the upper bound is liveness only (the figure itself: benchmarks/measure_master_lost.py)
    assert got.t_last_master <= got.t_kill
    assert got.t_zero - got.t_last_master >= timeout
    assert got.kill_to_zero < timeout + 2.0


@pytest.mark.parametrize("timeout_ms", [5.0, 50.0])
def test_master_timeout_is_configurable(timeout_ms: float) -> None:
    """The watchdog's timeout from sim.yaml (master_timeout_ms), on explicit device times."""
    from rig.drivers.profiles.rig_nodes.amplifier import AmplifierDriver
    from rig.drivers.profiles.rig_nodes.master import Master
    from rig.sim_device.device import SimConfig, SimDevice
    lay = load_layout()
    out: list[can.Message] = []
    dev = SimDevice(lay, load_config().plant, SimConfig(master_timeout_ms=timeout_ms), "real", 1e-3,
                    lambda m: out.append(can.Message(arbitration_id=m.arbitration_id, data=bytes(m.data))))

    class Wire:
        now = 0.0

        def send(self, msg, timeout=None):
            dev.handle(msg, self.now)

    wire = Wire()
    master, amp = Master(lay, wire), AmplifierDriver(lay, wire)
    master.nmt(NMT_START)
    amp.enable(5.0)
    wire.now = 1.0
    master.bus.send(can.Message(arbitration_id=lay.sync.cob_id, is_extended_id=False, data=[1]))  # the last master frame
    assert dev.next_timer(1.0) == pytest.approx(min(timeout_ms, lay.spec.heartbeat_period_ms) / 1e3)
    dev.poll(1.0 + timeout_ms / 1e3 * 0.999)
    assert dev.applied == 5.0
    dev.poll(1.0 + timeout_ms / 1e3 + 1e-9)
    assert dev.applied == 0.0 and dev.amp_fault == EMCY_MASTER_LOST
    emcy = [m for m in out if m.arbitration_id == lay.amplifier_emcy.cob_id]
    assert [lay.amplifier_emcy.unpack(m.data)[0] for m in emcy] == [EMCY_MASTER_LOST]


# -- SIGINT / SIGTERM ------------------------------------------------------------------------------

@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_stops_at_next_tick_disables_and_prints_summary(sig: int, code: int) -> None:
    from rig.commands.run import execute
    cfg = lockstep_config(3.0)
    sink = RecordingSink(on_tick=lambda k: os.kill(os.getpid(), sig) if k == 500 else None)
    result = execute(cfg, None, quiet=True, sink=sink)
    assert result.exit_code == code
    reason = "interrupted (Ctrl-C)" if sig == signal.SIGINT else "stopped by SIGTERM"
    assert result.reason == reason
    assert 501 <= result.counters.ticks <= 502
    assert_stopped_safely(cfg, sink, result)
    text = format_summary(result, cfg)
    assert reason in text and "shutdown: amplifier disabled" in text
    assert signal.getsignal(sig) is not None and signal.getsignal(sig) != sink   # handlers restored


# -- the bus goes away mid-run ---------------------------------------------------------------------

ENOBUFS = can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
ENETDOWN = can.CanOperationError("Error receiving: Network is down", errno.ENETDOWN)


@pytest.mark.parametrize("kind", ["send", "recv"])
def test_bus_gone_stops_with_one_line_reason(kind: str) -> None:
    cfg = lockstep_config(3.0)
    inner = direct_bus(cfg)
    bus = FailingBus(inner, fail_send_at=2000, send_error=ENOBUFS) if kind == "send" else \
        FailingBus(inner, fail_recv_after=3000, recv_error=ENETDOWN)
    result, sink = run_loop(cfg, bus)
    assert result.exit_code == EXIT_FAULT
    expect = ("CAN bus error: Failed to transmit: No buffer space available [ENOBUFS]" if kind == "send"
              else "CAN bus error: Error receiving: Network is down [ENETDOWN]")
    assert result.reason == expect and "\n" not in result.reason
    assert 0 < result.counters.ticks < 3000
    assert result.records.n == result.counters.ticks
    if kind == "send":
        # sending is still impossible: the stop sequence says so, and who covers
        assert not result.shutdown_ok and "watchdog" in result.shutdown
        assert result.shutdown.startswith("FAILED: amplifier disable not sent (Failed to transmit")
    else:
        assert_stopped_safely(cfg, sink, result)      # receiving died, sending still works
    assert format_summary(result, cfg).splitlines()[0].endswith(expect)


def test_transient_send_error_stops_but_the_amplifier_is_still_disabled() -> None:
    cfg = lockstep_config(2.0)
    bus = FailingBus(direct_bus(cfg), fail_send_at=1500, send_error=ENOBUFS, failures=1)
    result, sink = run_loop(cfg, bus)
    assert result.exit_code == EXIT_FAULT and "ENOBUFS" in result.reason
    assert_stopped_safely(cfg, sink, result)


def test_bus_off_error_frame_stops() -> None:
    cfg = lockstep_config(2.0)
    busoff = can.Message(arbitration_id=0x040, is_error_frame=True, is_extended_id=False, data=bytes(8))
    inner = InjectingBus(direct_bus(cfg), [busoff], every=3000)
    result, sink = run_loop(cfg, inner)
    assert result.exit_code == EXIT_FAULT and "bus-off" in result.reason
    assert result.counters.error_frames == 1
    assert_stopped_safely(cfg, sink, result)


def test_bus_gone_via_cli_exits_nonzero(monkeypatch, capsys) -> None:
    from contextlib import contextmanager

    from rig.cli import main
    from rig.commands import run as run_cmd

    @contextmanager
    def failing_bus(cfg, iface):
        bus = FailingBus(direct_bus(cfg), fail_send_at=500, send_error=ENOBUFS)
        try:
            yield bus
        finally:
            bus.shutdown()

    monkeypatch.setattr(run_cmd, "rig_bus", failing_bus)
    code = main(["run", "--clock", "sim", "--duration", "2", "--quiet"])
    out = capsys.readouterr().out
    assert code == 1
    assert "CAN bus error: Failed to transmit: No buffer space available [ENOBUFS]" in out.splitlines()[0]
    assert "shutdown: FAILED" in out


# -- amplifier EMCY / fault status -----------------------------------------------------------------

def test_amplifier_emcy_stops_driving_with_decoded_reason() -> None:
    cfg = with_faults(lockstep_config(3.0), amp_fault_at_s=1.0)
    result, sink = run_loop(cfg, direct_bus(cfg))
    assert result.exit_code == EXIT_FAULT
    assert result.reason == "amplifier EMCY 0x2310: over-current"
    assert result.counters.ticks == 1001            # the EMCY of SYNC 1000 stops the next tick
    assert [e for e in sink.kinds("emcy")] == [{"node": "amplifier", "code": 0x2310, "text": "over-current"}]
    assert_stopped_safely(cfg, sink, result)


def test_amplifier_fault_status_without_emcy_stops() -> None:
    cfg = with_faults(lockstep_config(3.0), amp_fault_at_s=1.0, amp_fault_code=0x4210,
                      drop_tx_rate=1.0, tx_frames=("amplifier_emcy",))
    result, sink = run_loop(cfg, direct_bus(cfg))
    assert result.exit_code == EXIT_FAULT
    assert result.reason.startswith("amplifier reports fault (statusword 0x") and "last EMCY: none" in result.reason
    assert result.counters.ticks == 1002
    assert_stopped_safely(cfg, sink, result)


def test_amplifier_fault_via_cli_exit_1_decoded(tmp_path, capsys) -> None:
    from rig.cli import main
    from tests.helpers import config_dir_copy
    d = config_dir_copy(tmp_path, sim={"faults": {"amp_fault_at_s": 0.5, "amp_fault_code": 0x4210}})
    code = main(["run", "--config", str(d), "--clock", "sim", "--duration", "2", "--quiet"])
    out = capsys.readouterr().out
    assert code == 1 and "amplifier EMCY 0x4210: temperature error 0x4210" in out.splitlines()[0]


# -- malformed or unknown frames -------------------------------------------------------------------

def test_corrupted_dlc_frames_counted_per_frame_and_ignored() -> None:
    cfg = with_faults(lockstep_config(3.0), corrupt_rate=0.05, corrupt_kind="dlc", seed=2)
    bus = direct_bus(cfg)
    result, sink = run_loop(cfg, bus)
    assert result.exit_code == EXIT_OK, result.reason
    corrupted = dict(bus.device.faults.corrupted)
    assert set(corrupted) >= {"encoder_position", "amplifier_status"}
    assert result.counters.malformed_by_frame == corrupted
    assert result.counters.malformed_frames == sum(corrupted.values())
    assert result.counters.missed_samples == corrupted["encoder_position"]
    # the first of each kind is logged, not every one
    assert sorted(e["frame"] for e in sink.kinds("malformed_frame")) == sorted(corrupted)
    line = format_summary(result, cfg)
    assert f"malformed {sum(corrupted.values())} (encoder_position {corrupted['encoder_position']}" in line


def test_garbage_encoder_payload_is_caught_by_the_counter_echo() -> None:
    cfg = with_faults(lockstep_config(3.0), corrupt_rate=0.05, corrupt_kind="payload",
                      tx_frames=("encoder_position",), seed=2)
    bus = direct_bus(cfg)
    result, _ = run_loop(cfg, bus)
    c = result.counters
    assert result.exit_code == EXIT_OK, result.reason
    # every garbage frame was rejected: reserved status bits set (malformed), wrong SYNC counter
    # (stale) or fault/invalid status bits
    assert c.missed_samples == bus.device.faults.corrupted["encoder_position"]
    assert c.stale_samples + c.malformed_by_frame["encoder_position"] > 0.9 * c.missed_samples


def test_unknown_and_odd_frames_counted_per_kind_never_crash() -> None:
    lay = load_layout()
    enc = lay.encoder_position.cob_id
    frames = [
        can.Message(arbitration_id=0x3A5, is_extended_id=False, data=b"\x01\x02"),          # unknown id
        can.Message(arbitration_id=0x1234567, is_extended_id=True, data=b"\x00" * 8),       # extended id
        can.Message(arbitration_id=enc, is_extended_id=False, is_remote_frame=True, dlc=6),  # RTR on a PDO id
        can.Message(arbitration_id=0x004, is_error_frame=True, is_extended_id=False, data=bytes(8)),  # ctrl error
        can.Message(arbitration_id=lay.amplifier_emcy.cob_id, is_extended_id=False, data=b"\x10"),   # short EMCY
        can.Message(arbitration_id=enc, is_extended_id=False, data=b"\xff" * 8),             # long position
    ]
    cfg = lockstep_config(2.0)
    bus = InjectingBus(direct_bus(cfg), frames, every=40)
    result, sink = run_loop(cfg, bus)
    c = result.counters
    assert result.exit_code == EXIT_OK, result.reason
    n = bus.injected
    assert n > 100
    per = {i: len(range(i, n, len(frames))) for i in range(len(frames))}
    assert c.unknown_by_kind == {"id 0x3A5": per[0], "extended id 0x01234567": per[1],
                                 f"remote frame 0x{enc:03X}": per[2]}
    assert c.unknown_frames == per[0] + per[1] + per[2]
    assert c.malformed_by_frame == {"amplifier_emcy": per[4], "encoder_position": per[5]}
    assert c.error_frames == per[3]                  # a controller error frame: counted, not fatal
    text = format_summary(result, cfg)
    assert "unknown" in text and "id 0x3A5" in text and "amplifier_emcy" in text


# -- the 1 kHz deadline missed (overrun) -----------------------------------------------------------



def run_realtime_with_stall(cfg, at: int, stall_s: float):
    """Feed-forward only (as in the encoder-latency row): on a loaded machine late ticks with
    feedback on were seen to swing the pendulum into the angle limit (0.56 rad at load 16), which
    is not what these rows are about; the pendulum is stable open loop."""
    cfg = cfg.replace(controller={"feedback": False})
    with runner.rig_bus(cfg, None) as inner:
        bus = StallingBus(inner, at=at, stall_s=stall_s)
        sink = RecordingSink()
        try:
            result = ControlLoop(cfg, bus, sink).run()
        finally:
            bus.shutdown()
    return result, sink


def test_overrun_counted_and_logged_with_its_size() -> None:
    # send number 2 + 2·200 (start: heartbeat, NMT, enable; then SYNC + command per tick) ≈ tick 200's SYNC
    cfg = realtime_cfg()
    result, sink = run_realtime_with_stall(cfg, at=3 + 2 * 200 + 1, stall_s=0.005)
    c = result.counters
    assert result.exit_code == EXIT_OK, result.reason
    assert c.missed_deadlines >= 4 and c.max_overrun >= 0.004
    sizes = {e["tick"]: e["overrun_us"] for e in sink.kinds("overrun")}
    assert len(sink.kinds("overrun")) == c.missed_deadlines
    assert max(sizes.values()) >= 4000 and any(195 <= k <= 205 for k in sizes)
    assert f"missed deadlines {c.missed_deadlines} (largest" in format_summary(result, cfg)


@pytest.mark.parametrize("budget", [0, 3])
def test_overrun_budget_stops_safely(budget: int) -> None:
    cfg = realtime_cfg(overrun_budget=budget)
    result, sink = run_realtime_with_stall(cfg, at=3 + 2 * 200 + 1, stall_s=0.005)
    c = result.counters
    assert result.exit_code == EXIT_FAULT
    assert result.reason.startswith(f"overrun budget exceeded: {budget + 1} ticks missed the 1 ms deadline"), \
        result.reason
    assert c.missed_deadlines == budget + 1
    assert c.ticks <= 205                            # the 5 ms stall at tick 200 alone is ≥ 4 overruns
    assert_stopped_safely(cfg, sink, result)
