"""The cia402 profile on the embedded in-process wire (lockstep): bring-up, numbers, checks.

The same logic the VM tests run over vcan0 (tests/socketcan/test_cia402.py), fast enough for
CI's main step: the simulated drive and encoder answer inline, so every run is deterministic.
"""
from __future__ import annotations

import re
import threading
from pathlib import Path

import numpy as np
import pytest

from rig.config.load import load_config
from rig.drivers.profiles.cia402 import state as sm
from rig.drivers.profiles.cia402.canopen_setup import SdoLink, read
from rig.drivers.profiles.cia402.cia406 import PositionScale
from rig.drivers.inproc import InProcessWire
from rig.drivers.profiles.cia402.profile import System
from rig.drivers.system import FrameStats, SystemTiming
from rig.control.loop import EXIT_FAULT, EXIT_OK
from rig.runner import run
from rig.sim_device.runner import InlineDevice
from rig.analysis.summary import format_summary
from tests.helpers import config_dir_copy

ROOT = Path(__file__).resolve().parents[1]
PHYSICS = ("t", "theta_d", "theta_raw", "sensed", "velocity", "error", "v_d", "v_a", "missed", "v_applied")


def _cfg(tmp_path: Path | None = None, duration: float = 2.0, **cia402) -> object:
    if cia402:
        cfg = load_config(config_dir_copy(tmp_path, cia402=cia402))
    else:
        cfg = load_config()
    return cfg.with_hardware("cia402").replace(loop={"clock": "sim", "duration": duration})


def _default(duration: float = 2.0):
    return load_config().replace(loop={"clock": "sim", "duration": duration})


class _Obs:
    def __init__(self) -> None:
        self.events: list[tuple[str, dict]] = []
        self.statuses = []

    def on_truth(self, tick: int, angle: float) -> None:
        pass

    def on_drive_status(self, status) -> None:
        self.statuses.append((status.tick, status.word))

    def on_event(self, kind: str, **data) -> None:
        self.events.append((kind, data))


def _brought_up(cfg):
    """A cia402 System configured and activated on a closed in-process wire with the inline device."""
    wire = InProcessWire("cia402-test", closed=True)
    from rig.control.hardware import rig_filters
    bus = wire.bus(can_filters=rig_filters(cfg))
    dev = InlineDevice(wire, cfg.hardware_config, cfg.plant, cfg.sim, "sim", cfg.control.loop.period,
                       profile="cia402").device
    timing = SystemTiming(period=cfg.control.loop.period, lockstep=True, answer_timeout=1.0, startup_timeout=1.0)
    obs = _Obs()
    system = System(bus, timing, obs, FrameStats(), cfg.hardware_config)
    system.configure()
    system.activate()
    return wire, bus, dev, system, obs


# -- the same physics as the default profile --
def test_voltage_mode_records_equal_the_default_profile_bit_for_bit() -> None:
    a, b = run(_default()), run(_cfg())
    assert a.exit_code == EXIT_OK and b.exit_code == EXIT_OK, (a.reason, b.reason)
    assert a.counters.ticks == b.counters.ticks == 2000
    for name in PHYSICS:
        x, y = a.records[name], b.records[name]
        assert np.array_equal(x, y, equal_nan=True), name
    assert np.array_equal(a.records["theta_true"], b.records["theta_true"], equal_nan=True)


def test_the_summary_prints_the_same_peak_to_peak_lines() -> None:
    lines = {}
    for hw, cfg in (("rig_nodes", _default(4.0)), ("cia402", _cfg(duration=4.0))):
        result = run(cfg)
        assert result.exit_code == EXIT_OK
        lines[hw] = [ln for ln in format_summary(result, cfg).splitlines() if "peak-to-peak" in ln]
    assert len(lines["rig_nodes"]) == 2 and lines["rig_nodes"] == lines["cia402"]


# -- bring-up --
def test_bring_up_maps_reads_back_and_the_nodes_answer_as_402_and_406_devices() -> None:
    cfg = _cfg()
    wire, bus, dev, system, obs = _brought_up(cfg)
    try:
        pdos = system.found["pdos"]
        assert pdos["encoder TPDO"]["entries"] == ["0x6004:00/32"] and pdos["encoder TPDO"]["trans"] == 1
        assert pdos["drive RPDO"]["entries"] == ["0x6040:00/16", "0x2010:00/16"]
        assert pdos["drive RPDO"]["trans"] == 255
        assert pdos["drive TPDO"]["entries"] == ["0x6041:00/16", "0x2011:00/16"]
        # the encoder's mapping is fixed: the writes were refused and the rig used what it read back
        assert "encoder TPDO" in system.found["refused_writes"]
        # an independent SDO client after bring-up: device types, the mapping, the consumer, the mode
        link = SdoLink(bus, 1.0, 1, lambda m: None, lambda: None)
        drive = link.add(0x20, str(ROOT / "configs/eds/drive.eds"))
        enc = link.add(0x10, str(ROOT / "configs/eds/encoder.eds"))
        assert read(drive, 0x1000) & 0xFFFF == 0x0192
        assert read(enc, 0x1000) & 0xFFFF == 0x0196
        assert read(drive, 0x1600, 0) == 2 and read(drive, 0x1600, 1) == 0x60400010 and read(drive, 0x1600, 2) == 0x20100010
        assert read(drive, 0x1016, 1) == (0x01 << 16) | 25
        assert read(drive, 0x6007) == 2 and read(drive, 0x6061) == -1 and read(drive, 0x1017) == 100
        assert sm.decode_state(read(drive, 0x6041)) == sm.OPERATION_ENABLED
        # no canopen Notifier thread was ever started on the loop's bus
        assert not [t for t in threading.enumerate() if "notifier" in t.name.lower() or "Notifier" in repr(t)]
        assert system.link is None
    finally:
        bus.shutdown()


def test_a_drive_refusing_to_enable_is_exit_1_naming_its_state(tmp_path) -> None:
    cfg = _cfg(tmp_path, simulated={"behaviour": "refuse_enable"}).replace(loop={"startup_timeout": 0.3})
    result = run(cfg)
    assert result.exit_code == EXIT_FAULT
    assert result.reason.startswith("drive did not reach operation enabled within loop.startup_timeout 0.3 s: "
                                    "it stays in 'switch on disabled' (statusword 0x0240)"), result.reason
    assert result.counters.ticks == 0


def test_a_silent_drive_that_looks_enabled_but_applies_nothing_is_exit_1(tmp_path) -> None:
    # the loop's own applied-vs-commanded check (the bring-up direction check's no-motion line for
    # the same drive is tests/test_polarity.py's)
    result = run(_cfg(tmp_path, simulated={"behaviour": "silent"}).replace(direction_check={"enabled": False}))
    assert result.exit_code == EXIT_FAULT
    assert result.reason.startswith("drive does not apply the command"), result.reason
    assert result.counters.ticks < 200


def test_the_drives_own_heartbeat_consumer_cuts_it_when_the_master_goes_quiet(monkeypatch) -> None:
    cfg = _cfg()
    wire, bus, dev, system, obs = _brought_up(cfg)
    armed = dev.now                         # the consumer's start: the activate heartbeat (after the zero's watch)
    try:
        system._hb_every = 10 ** 9          # the rig stops its heartbeat (as a killed rig does)
        for k in range(60):
            system.poll()
            system.read(k)
            system.write(1.0)
        lost = dev.master_lost_at
        assert lost is not None and 0.025 < lost - armed <= 0.027       # consumer T = 25 ms of simulated time
        assert dev.state402 == sm.SWITCH_ON_DISABLED and dev.applied == 0.0      # 0x6007 = 2
        assert system.fault is not None and "EMCY 0x8130" in system.fault.reason
    finally:
        bus.shutdown()


def test_with_heartbeats_the_consumer_never_trips() -> None:
    cfg = _cfg()
    wire, bus, dev, system, obs = _brought_up(cfg)
    try:
        for k in range(300):
            system.poll()
            system.read(k)
            system.write(0.5)
        assert dev.master_lost_at is None and system.fault is None and dev.applied == 0.5
    finally:
        bus.shutdown()


def _variant_eds(tmp_path: Path) -> Path:
    """configs/ with EDS files mapped otherwise: position in encoder TPDO2 at another COB-ID, the
    drive's RPDO2/TPDO2 at other COB-IDs with the statusword second."""
    d = config_dir_copy(tmp_path)
    enc = (d / "eds/encoder.eds").read_text()
    enc = enc.replace("[1800sub1]\nParameterName=COB-ID\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\n"
                      "DefaultValue=$NODEID+0x180", "[1800sub1]\nParameterName=COB-ID\nObjectType=0x7\n"
                      "DataType=0x0007\nAccessType=rw\nDefaultValue=$NODEID+0x80000180")
    enc = enc.replace("DefaultValue=$NODEID+0x80000280", "DefaultValue=0x3A5")
    # TPDO1's fixed map empty, TPDO2's holds the position
    enc = re.sub(r"(\[1A00sub0\][^\[]*DefaultValue=)1", r"\g<1>0", enc)
    enc = re.sub(r"(\[1A00sub1\][^\[]*DefaultValue=)0x60040020", r"\g<1>0", enc)
    enc = re.sub(r"(\[1A01sub0\][^\[]*DefaultValue=)0", r"\g<1>1", enc)
    enc = re.sub(r"(\[1A01sub1\][^\[]*DefaultValue=)0", r"\g<1>0x60040020", enc)
    (d / "eds/encoder.eds").write_text(enc)
    drv = (d / "eds/drive.eds").read_text()
    drv = drv.replace("DefaultValue=$NODEID+0x200", "DefaultValue=$NODEID+0x80000200")
    drv = drv.replace("DefaultValue=$NODEID+0x80000300", "DefaultValue=0x333")
    drv = drv.replace("DefaultValue=$NODEID+0x180", "DefaultValue=$NODEID+0x80000180")
    drv = drv.replace("DefaultValue=$NODEID+0x80000280", "DefaultValue=0x2B7")
    # the drive's TPDO2 map fixed (read-only), voltage actual before the statusword: the rig's writes are
    # refused and it decodes what the device holds
    drv = re.sub(r"(\[1A01sub[0-8]\][^\[]*AccessType=)rw", r"\g<1>ro", drv)
    for mapping in ("1601", "1A01"):
        first = "0x60400010" if mapping == "1601" else "0x20110010"
        second = "0x20100010" if mapping == "1601" else "0x60410010"
        drv = re.sub(rf"(\[{mapping}sub0\][^\[]*DefaultValue=)0", r"\g<1>2", drv)
        drv = re.sub(rf"(\[{mapping}sub1\][^\[]*DefaultValue=)0", rf"\g<1>{first}", drv)
        drv = re.sub(rf"(\[{mapping}sub2\][^\[]*DefaultValue=)0", rf"\g<1>{second}", drv)
    (d / "eds/drive.eds").write_text(drv)
    return d


def test_an_eds_with_another_mapping_works_unchanged(tmp_path) -> None:
    d = _variant_eds(tmp_path)
    cfg = load_config(d).with_hardware("cia402").replace(loop={"clock": "sim", "duration": 2.0})
    result = run(cfg)
    assert result.exit_code == EXIT_OK, result.reason
    pdos = result.hardware["pdos"]
    assert pdos["encoder TPDO"]["pdo"] == 2 and pdos["encoder TPDO"]["cob_id"] == 0x3A5
    assert pdos["drive RPDO"]["pdo"] == 2 and pdos["drive RPDO"]["cob_id"] == 0x333
    assert pdos["drive TPDO"]["pdo"] == 2 and pdos["drive TPDO"]["cob_id"] == 0x2B7
    assert pdos["drive TPDO"]["entries"] == ["0x2011:00/16", "0x6041:00/16"]
    assert pdos["encoder TPDO"]["entries"] == ["0x6004:00/32"]
    base = run(_default())
    for name in PHYSICS:
        assert np.array_equal(base.records[name], result.records[name], equal_nan=True), name


def test_synchronous_rpdo_delays_the_command_by_one_period(tmp_path) -> None:
    a = run(_cfg())
    b = run(_cfg(tmp_path, drive={"rpdo_transmission": 1}))
    assert a.exit_code == EXIT_OK and b.exit_code == EXIT_OK, b.reason
    # the drive reports (at SYNC k) the command it applied from SYNC k on: tick k−1's in both modes,
    # but with trans type 1 it was applied one period later, so the angles differ
    assert not np.array_equal(a.records["theta_raw"], b.records["theta_raw"])
    assert b.hardware["pdos"]["drive RPDO"]["trans"] == 1


def test_torque_mode_runs_and_tracks(tmp_path) -> None:
    result = run(_cfg(tmp_path, drive={"operation": "torque"}))
    assert result.exit_code == EXIT_OK, result.reason
    assert result.hardware["operation"] == "torque"
    err = result.records["error"][1000:]
    assert np.nanmax(np.abs(err)) < 0.05 * 0.2 * 10        # tracks the 0.2 rad reference (not diverging)


def test_mode_not_supported_is_a_bring_up_stop(tmp_path) -> None:
    result = run(_cfg(tmp_path, drive={"voltage": {"mode": -7}}))
    assert result.exit_code == EXIT_FAULT
    assert result.reason == "bring-up: drive reports mode 0 in 0x6061 after 0x6060 = -7 (voltage mode not supported?)"


def test_wrong_counts_per_rev_is_a_bring_up_stop(tmp_path) -> None:
    result = run(_cfg(tmp_path, encoder={"counts_per_rev": 4096}))
    assert result.exit_code == EXIT_FAULT and "0x6001" in result.reason and "4096" in result.reason


# -- the two tables --
def test_the_402_transition_table() -> None:
    cw_prev = 0
    assert sm.next_state(sm.SWITCH_ON_DISABLED, 0x0F, cw_prev) == (sm.SWITCH_ON_DISABLED, None)   # shutdown skipped
    assert sm.next_state(sm.SWITCH_ON_DISABLED, 0x07, cw_prev) == (sm.SWITCH_ON_DISABLED, None)
    assert sm.next_state(sm.SWITCH_ON_DISABLED, 0x06, cw_prev) == (sm.READY, "2")
    assert sm.next_state(sm.READY, 0x0F, cw_prev) == (sm.OPERATION_ENABLED, "3+4")
    assert sm.next_state(sm.READY, 0x07, cw_prev) == (sm.SWITCHED_ON, "3")
    assert sm.next_state(sm.SWITCHED_ON, 0x0F, cw_prev) == (sm.OPERATION_ENABLED, "4")
    assert sm.next_state(sm.OPERATION_ENABLED, 0x06, cw_prev) == (sm.READY, "8")
    assert sm.next_state(sm.OPERATION_ENABLED, 0x02, cw_prev) == (sm.QUICK_STOP, "11")
    assert sm.next_state(sm.FAULT, 0x80, 0x80) == (sm.FAULT, None)           # no rising edge
    assert sm.next_state(sm.FAULT, 0x80, 0x00) == (sm.SWITCH_ON_DISABLED, "15")
    for state, word in sm.STATUS_WORD.items():
        assert sm.decode_state(word) == state
        assert sm.decode_state(word | 0xFF90) == state or state in (sm.NOT_READY, sm.SWITCH_ON_DISABLED,
                                                                   sm.FAULT, sm.FAULT_REACTION)
    assert sm.decode_state(0x0627) == sm.OPERATION_ENABLED and 0x0627 & 0x6F == 0x27


def test_cia406_position_unwraps_around_the_preset() -> None:
    # the count in the encoder's own sense: 0x6000's code-sequence bit is not applied by the rig
    s = PositionScale(total_range=16_384_000, preset=0)
    assert s.raw(-1) == 16_383_999 and s.signed_counts(16_383_999) == -1 and s.signed_counts(1) == 1
    s = PositionScale(total_range=4000, preset=3990)
    assert s.signed_counts(5) == 15 and s.signed_counts(3989) == -1
    for counts in range(-1999, 2001, 7):
        assert s.signed_counts(s.raw(counts)) == counts
    with pytest.raises(ValueError):
        PositionScale(total_range=4000, preset=4000)
