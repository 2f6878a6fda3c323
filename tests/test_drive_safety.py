"""Safety from what the drive reports (issue 10 item 5), and the hardware-interface split.

Each misbehaving drive is the simulated amplifier with one behaviour changed, on the embedded
lockstep wire: the rig must stop with exit 1 and a one-line reason, never "completed".
"""
from __future__ import annotations

import ast
from pathlib import Path

import can
import pytest

from rig.drivers.inproc import InProcessWire
from rig.drivers.canopen_ids import EMCY_MASTER_LOST
from rig.drivers.profiles.rig_nodes.protocol import SW_OPERATION_ENABLED, SW_VOLTAGE_LIMIT
from rig.control.loop import EXIT_FAULT, EXIT_OK
from rig.sim_device.runner import InlineDevice
from tests.fault_helpers import assert_stopped_safely, direct_bus, run_loop
from tests.test_loop import lockstep_config

ROOT = Path(__file__).resolve().parents[1]


def _patched(cfg, **methods):
    bus = direct_bus(cfg)
    for name, fn in methods.items():
        setattr(bus.device, name, fn.__get__(bus.device))
    return bus


def test_a_drive_that_never_enables_is_a_stop_at_its_first_status() -> None:
    cfg = lockstep_config(3.0)

    def refuse(self) -> None:          # the statusword never says enabled, applies 0 V, no fault, no EMCY
        self.amp_enabled = False
        self.applied = 0.0
    bus = _patched(cfg, _update_applied=refuse)
    result, sink = run_loop(cfg, bus)
    assert result.exit_code == EXIT_FAULT
    assert result.reason.startswith("drive is not in operation enabled at start: it reports 'ready'"), result.reason
    assert result.counters.ticks <= 2
    assert_stopped_safely(cfg, sink, result)


def test_an_enabled_looking_drive_that_applies_nothing_is_a_stop() -> None:
    cfg = lockstep_config(3.0)
    bus = direct_bus(cfg)
    dev = bus.device
    dev._update_applied = lambda: setattr(dev, "applied", 0.0)      # 0 V out, whatever is commanded
    send, status = dev._send, cfg.layout.amplifier_status

    def no_limit_bit(m: can.Message) -> None:      # ... and it does not say so: enabled, no fault, no limit
        if m.arbitration_id == status.cob_id:
            sw, cur, v = status.unpack(m.data)
            m = can.Message(arbitration_id=m.arbitration_id, is_extended_id=False,
                            data=status.pack(sw & ~SW_VOLTAGE_LIMIT, cur, v))
        send(m)
    dev._send = no_limit_bit
    result, sink = run_loop(cfg, bus)
    assert result.exit_code == EXIT_FAULT
    assert result.reason.startswith("drive does not apply the command"), result.reason
    assert "11 ticks in a row" in result.reason
    assert result.counters.ticks < 100
    assert_stopped_safely(cfg, sink, result)


def test_a_drive_leaving_operation_enabled_mid_run_is_a_stop() -> None:
    cfg = lockstep_config(3.0)
    bus = direct_bus(cfg)
    dev = bus.device
    send, encoder_id = dev._send, cfg.layout.encoder_position.cob_id

    def drop_out(m: can.Message) -> None:
        if m.arbitration_id == encoder_id and dev.syncs == 1501:   # SYNC 1500: before its status is built
            dev.amp_enabled = False       # drops out quietly: no fault bit, no EMCY
            dev._update_applied()
        send(m)
    dev._send = drop_out
    result, sink = run_loop(cfg, bus)
    assert result.exit_code == EXIT_FAULT
    assert result.reason.startswith("drive left operation enabled at tick 1500"), result.reason
    assert result.counters.ticks == 1501


def test_a_drive_that_stops_reporting_is_a_stop() -> None:
    cfg = lockstep_config(3.0)
    bus = direct_bus(cfg)
    dev = bus.device
    send = dev._send
    status_id = cfg.layout.amplifier_status.cob_id
    dev._send = lambda m: None if (m.arbitration_id == status_id and dev.syncs > 500) else send(m)
    result, _ = run_loop(cfg, bus)
    assert result.exit_code == EXIT_FAULT
    assert result.reason.startswith("drive silent: no status for 21 ticks"), result.reason


def test_reserved_statusword_bits_count_as_malformed_not_as_a_fault() -> None:
    cfg = lockstep_config(2.0)
    bus = direct_bus(cfg)
    dev = bus.device
    send = dev._send
    status_id = cfg.layout.amplifier_status.cob_id

    def garble(m: can.Message) -> None:
        if m.arbitration_id == status_id and dev.syncs % 100 == 0:
            m = can.Message(arbitration_id=m.arbitration_id, is_extended_id=False,
                            data=bytes([0xED, 0xD7]) + bytes(m.data[2:]))     # 0xD7ED: reserved bits set
        send(m)
    dev._send = garble
    result, _ = run_loop(cfg, bus)
    assert result.exit_code == EXIT_OK, result.reason
    assert result.counters.malformed_by_frame == {"amplifier_status": 20}


def test_the_default_drive_passes_every_drive_check() -> None:
    cfg = lockstep_config(2.0)
    result, _ = run_loop(cfg, direct_bus(cfg))
    assert result.exit_code == EXIT_OK, result.reason
    applied, commanded = result.records["v_applied"][1:], result.records["v_a"][:-1]
    assert abs(applied - commanded).max() <= 0.001      # status k reports tick k-1's command, 1 mV/bit


def test_embedded_real_clock_watchdog_trips_between_syncs_further_apart_than_its_timeout(monkeypatch) -> None:
    """At a 25 ms period the 20 ms master watchdog must trip on the embedded device too
    (it did only on the threaded and two-process ones). The device's clock is driven here."""
    cfg = lockstep_config(1.0)
    lay = cfg.layout
    now = [0.0]
    monkeypatch.setattr(InlineDevice, "now", lambda self: now[0])
    wire = InProcessWire("watchdog", closed=True)
    rig = wire.bus()
    inline = InlineDevice(wire, lay, cfg.plant, cfg.sim, "real", 0.025)
    dev = inline.device
    send = lambda name, *v: rig.send(can.Message(arbitration_id=lay.codecs[name].cob_id, is_extended_id=False,
                                                 data=lay.codecs[name].pack(*v)))
    send("nmt", 0x01, 0)
    send("amplifier_command", 0x000F, 0)
    for i, t in enumerate((0.0, 0.010, 0.020)):      # SYNCs 10 ms apart: the watchdog holds
        now[0] = t
        send("sync", i + 1)
    assert dev.amp_enabled and not dev.amp_fault
    now[0] = 0.045                                    # 25 ms of silence, timeout 20 ms
    send("sync", 4)
    assert dev.amp_fault == EMCY_MASTER_LOST and dev.master_lost_at == pytest.approx(0.040)
    emcy = [m for m in iter(lambda: rig.recv(0.0), None) if m.arbitration_id == lay.amplifier_emcy.cob_id]
    assert [lay.amplifier_emcy.unpack(m.data)[0] for m in emcy] == [EMCY_MASTER_LOST]
    status = lay.amplifier_status.unpack(dev._amp_msg.data)[0]
    assert not status & SW_OPERATION_ENABLED


def test_the_loop_sees_no_frames_ids_or_nmt() -> None:
    """rig/control/loop.py and the control law work through the hardware interface only."""
    banned = {"arbitration_id", "cob_id", "NMT_START", "NMT_STOP", "NMT_RESET_COMM", "heartbeat", "sync",
              "can.Message", "layout", "codecs", "unpack", "pack_into"}
    for name in ("rig/control/loop.py", "rig/control/law.py", "rig/control/safety.py", "rig/control/recorder.py"):
        tree = ast.parse((ROOT / name).read_text(encoding="utf-8"))
        used = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)} | \
               {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
        assert not used & banned, (name, used & banned)
