"""The simulated devices obey the CANopen frames (driven directly, no threads, no clock)."""
from __future__ import annotations

import math

import can
import pytest

from rig.drivers.profiles.rig_nodes.amplifier import AmplifierDriver
from rig.drivers.profiles.rig_nodes.encoder import EncoderDriver
from rig.drivers.profiles.rig_nodes.master import Master
from rig.drivers.canopen_ids import EMCY_MASTER_LOST, NMT_START, NMT_STOP
from rig.drivers.profiles.rig_nodes.protocol import SW_OPERATION_ENABLED, SW_VOLTAGE_LIMIT, load_layout
from rig.sim_device.device import SimConfig, SimDevice
from rig.plant import PendulumParams
from rig.sim_device.plant import LinearPlant

LAYOUT = load_layout()
T = 1e-3


class Wire:
    """A bus stand-in that hands the rig's frames straight to the device, in order."""

    def __init__(self, device_cfg: SimConfig = SimConfig(), clock: str = "sim") -> None:
        self.out: list[can.Message] = []
        self.now = 0.0
        self.dev = SimDevice(LAYOUT, PendulumParams(), device_cfg, clock, T,
                             lambda m: self.out.append(can.Message(arbitration_id=m.arbitration_id,
                                                                   data=bytes(m.data))))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.dev.handle(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                                    data=bytes(msg.data)), self.now)

    def take(self, name: str) -> list[can.Message]:
        cob = LAYOUT.codecs[name].cob_id
        got = [m for m in self.out if m.arbitration_id == cob]
        self.out = [m for m in self.out if m.arbitration_id != cob]
        return got


def sync(master: Master) -> int:
    """One SYNC with the master's next counter (1..overflow), the frame the rig_nodes profile sends."""
    master.counter = master.counter % master.overflow + 1
    master.bus.send(can.Message(arbitration_id=LAYOUT.sync.cob_id, is_extended_id=False, data=[master.counter]))
    return master.counter


def status(wire: Wire) -> tuple[bool, float, bool]:
    """(operation enabled, applied voltage, limiting) of the amplifier's one status frame."""
    (frame,) = wire.take("amplifier_status")
    st = LAYOUT.amplifier_status.decode(frame.data)
    return bool(st["statusword"] & SW_OPERATION_ENABLED), st["voltage"], bool(st["statusword"] & SW_VOLTAGE_LIMIT)


def started(cfg: SimConfig = SimConfig(), clock: str = "sim"):
    wire = Wire(cfg, clock)
    master, amp, enc = Master(LAYOUT, wire), AmplifierDriver(LAYOUT, wire), EncoderDriver(LAYOUT)
    master.nmt(NMT_START)
    return wire, master, amp, enc


def test_no_pdo_before_nmt_start() -> None:
    wire = Wire()
    sync(Master(LAYOUT, wire))
    assert wire.take("encoder_position") == [] and wire.take("amplifier_status") == []


def test_sync_answered_with_counter_echo_and_quantised_angle() -> None:
    wire, master, amp, enc = started(SimConfig(initial_angle=0.01))
    counter = sync(master)
    (pos,) = wire.take("encoder_position")
    r = enc.handle_position(pos.data, 0.0)
    assert r.sync_counter == counter == 1
    assert r.counts == math.floor(0.01 / LAYOUT.rad_per_count)      # floor quantiser, 6 counts
    assert r.counts == 6 and r.valid


def test_round_quantiser() -> None:
    wire, master, amp, enc = started(SimConfig(initial_angle=6.6 * LAYOUT.rad_per_count, quantiser="round"))
    sync(master)
    assert enc.handle_position(wire.take("encoder_position")[0].data, 0.0).counts == 7


def test_amplifier_applies_clamps_and_disables() -> None:
    wire, master, amp, enc = started(SimConfig(voltage_limit=12.0))
    amp.enable(3.0)
    sync(master)
    enabled, voltage, _ = status(wire)
    assert enabled and voltage == pytest.approx(3.0)
    amp.send(20.0)
    sync(master)
    _, voltage, limiting = status(wire)
    assert voltage == pytest.approx(12.0) and limiting
    amp.disable()
    sync(master)
    enabled, voltage, _ = status(wire)
    assert not enabled and voltage == 0.0


def test_lockstep_advances_exactly_one_period_per_sync() -> None:
    wire, master, amp, enc = started(SimConfig(truth_output=True))
    amp.enable(2.0)
    ref = LinearPlant(PendulumParams())
    x = (0.0, 0.0)
    truth = LAYOUT.sim_truth
    for k in range(50):
        sync(master)
        (tr,) = wire.take("sim_truth")
        th, om = truth.unpack(tr.data)
        assert th == pytest.approx(x[0], abs=1e-6) and om == pytest.approx(x[1], abs=1e-5)
        x = ref.step(*x, 2.0, T)
    assert wire.dev.t == pytest.approx(49 * T)


def test_nmt_stop_silences_pdos_and_cuts_voltage() -> None:
    wire, master, amp, enc = started()
    amp.enable(4.0)
    master.nmt(NMT_STOP)
    sync(master)
    assert wire.take("encoder_position") == []
    assert wire.dev.applied == 0.0


def test_master_watchdog_real_clock() -> None:
    wire, master, amp, enc = started(SimConfig(master_timeout_ms=20.0), clock="real")
    amp.enable(4.0)
    sync(master)
    wire.dev.poll(0.019)
    assert wire.dev.applied == pytest.approx(4.0)
    wire.dev.poll(0.0211)
    assert wire.dev.applied == 0.0
    (emcy,) = wire.take("amplifier_emcy")
    assert amp.handle_emcy(emcy.data, 0.0) == EMCY_MASTER_LOST


def test_nmt_reset_is_answered_with_boot_up_and_stops_pdos() -> None:
    from rig.drivers.canopen_ids import NMT_RESET_COMM, STATE_BOOTUP
    wire, master, amp, enc = started()
    amp.enable(3.0)
    master.nmt(NMT_RESET_COMM, LAYOUT.nodes.encoder)          # the encoder alone
    (hb,) = wire.take("encoder_heartbeat")
    assert hb.data[0] == STATE_BOOTUP and wire.take("amplifier_heartbeat") == []
    master.nmt(NMT_RESET_COMM, 0)                              # everyone
    assert [m.data[0] for m in wire.take("encoder_heartbeat") + wire.take("amplifier_heartbeat")] == \
        [STATE_BOOTUP, STATE_BOOTUP]
    sync(master)                                              # pre-operational: no PDOs, no voltage
    assert wire.take("encoder_position") == [] and wire.take("amplifier_status") == []
    assert wire.dev.applied == 0.0


def test_real_clock_frames_are_timed_at_their_bus_stamp_however_late_they_are_handled() -> None:
    """A loaded machine may leave the device thread off the CPU for tens of ms: a frame handled
    late is still timed when it was on the bus (the watchdog counts from there), however late;
    only a stamp of another epoch (before the device started, or after now) falls back to now."""
    from rig.config.load import load_config
    from rig.sim_device.runner import DeviceRunner, device_filters
    cfg = load_config()
    bus = can.Bus(interface="virtual", channel="frame-time-test", can_filters=device_filters(cfg.layout))
    try:
        runner = DeviceRunner(bus, cfg.layout, cfg.plant, cfg.sim, "real", T)

        def stamped(device_time: float) -> can.Message:
            return can.Message(arbitration_id=LAYOUT.sync.cob_id, data=b"\x01",
                               timestamp=device_time + runner._t0 + runner._wall_offset)

        now = 10.0
        for age in (0.0, 0.001, 0.049, 0.2, 5.0):
            assert runner.frame_time(stamped(now - age), now) == pytest.approx(now - age, abs=1e-6)
        assert runner.frame_time(stamped(-0.5), now) == now              # before the device started
        assert runner.frame_time(stamped(now + 1.0), now) == now         # in the future
        assert runner.frame_time(can.Message(timestamp=1234.5), now) == now   # an adapter's own epoch
        lockstep = DeviceRunner(bus, cfg.layout, cfg.plant, cfg.sim, "sim", T)
        assert lockstep.frame_time(stamped(now - 0.2), now) == now
    finally:
        bus.shutdown()
