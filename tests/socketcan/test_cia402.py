"""The cia402 profile as two processes on a kernel CAN bus (vcan0), in the vcan VM.

    ../shared/vcan-vm/run-in-vcan-vm.sh .venv/bin/python -m pytest -m socketcan tests/socketcan/test_cia402.py

`sim-device --hardware cia402` runs as its own interpreter; the rig runs forked from the test
process (tests/socketcan/test_two_process.py explains why) or as `python -m rig.cli`. Lockstep
wherever the check allows, so the slow emulated guest changes no figure; every timeout is
generous and only reached when a test is about to fail. The test's own SDO client is a plain
canopen RemoteNode on its own socket (with canopen's Notifier: it is not the loop's bus).
"""
from __future__ import annotations

import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import canopen
import pytest

from rig import runner
from rig.config.load import load_config
from rig.drivers.profiles.cia402 import state as sm
from rig.drivers.bus import open_bus
from rig.analysis.summary import format_summary
from tests.helpers import config_dir_copy
from tests.socketcan.test_two_process import (KILL_LOOP, KILL_SAFETY, ForkedRig, _summary_lines,  # noqa: F401
                                               assert_kernel_sync_as_monitored, forked_device, wait_started)
from tests.test_cia402_embedded import _variant_eds

pytestmark = pytest.mark.socketcan

ROOT = Path(__file__).resolve().parents[2]
IFACE = "vcan0"
RUN_TIMEOUT = 300.0
RECV_TIMEOUT = 20.0
GUEST_LOOP = {"startup_timeout": 60.0, "lockstep_timeout": 30.0}
GUEST_CIA402 = {"sdo_timeout_s": 5.0}
DRIVE, ENCODER = 0x20, 0x10


class Cia402Device:
    """`sim-device --hardware cia402` in its own interpreter, output collected by reader threads."""

    def __init__(self, clock: str, config: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rig.sim_device.cli", "--iface", IFACE, "--hardware", "cia402",
             "--clock", clock, "--config", str(config)],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._serving = threading.Event()
        self._readers = [threading.Thread(target=self._read, args=(s,), daemon=True)
                         for s in (self.proc.stdout, self.proc.stderr)]
        for r in self._readers:
            r.start()
        wait_started(self._serving.wait, self.proc.pid, lambda: self.proc.poll() is None,
                     f"sim-device did not start serving: {self.output}")
        assert self.proc.poll() is None, f"sim-device did not start serving: {self.output}"

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line.rstrip("\n"))
            if "serving on" in line:
                self._serving.set()
        self._serving.set()

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        code = self.proc.wait(timeout=RUN_TIMEOUT)
        for r in self._readers:
            r.join(timeout=RECV_TIMEOUT)
        return code


@pytest.fixture
def device() -> Iterator:
    procs: list[Cia402Device] = []

    def start(clock: str, config: Path) -> Cia402Device:
        p = Cia402Device(clock, config)
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.proc.poll() is None:
            p.proc.kill()
            p.proc.wait()


def _config(tmp_path: Path, control: dict | None = None, **cia402) -> Path:
    return config_dir_copy(tmp_path, control={"loop": GUEST_LOOP, **(control or {})},
                           cia402={**GUEST_CIA402, **cia402})


class SdoProbe:
    """An independent CANopen master for the checks: canopen's own Network and RemoteNodes."""

    def __init__(self, config: Path) -> None:
        self.network = canopen.Network()
        self.network.connect(interface="socketcan", channel=IFACE)
        self.nodes = {}
        for node_id, eds in ((DRIVE, "drive.eds"), (ENCODER, "encoder.eds")):
            n = self.network.add_node(node_id, str(config / "eds" / eds))
            n.sdo.RESPONSE_TIMEOUT, n.sdo.MAX_RETRIES = 5.0, 3
            self.nodes[node_id] = n

    def preoperational(self) -> None:
        """The rig's stop leaves the nodes stopped (no SDO there): back to pre-operational. The device
        handles frames in bus order, so the SDO requests that follow find it pre-operational."""
        self.network.send_message(0x000, bytes((0x80, 0)))

    def upload(self, node: int, index: int, sub: int = 0) -> int:
        data = self.nodes[node].sdo.upload(index, sub)
        return int.from_bytes(data, "little", signed=False)

    def close(self) -> None:
        self.network.disconnect()


def _rig_cli(config: Path, duration: str, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig.cli", "run", "--iface", IFACE, "--hardware", "cia402",
                           "--clock", "sim", "--duration", duration, "--config", str(config), "--quiet",
                           "--no-log", *extra], cwd=ROOT, capture_output=True, text=True, timeout=RUN_TIMEOUT)


def test_two_process_lockstep_prints_the_embedded_numbers_and_the_mapping_reads_back(tmp_path, device) -> None:
    config = _config(tmp_path)
    cfg = load_config(config).with_hardware("cia402").replace(loop={"clock": "sim", "duration": 3.0})
    embedded = format_summary(runner.run(cfg), cfg)
    dev = device("sim", config)
    proc = _rig_cli(config, "3")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    print(f"two-process:\n{proc.stdout}\nembedded:\n{embedded}")
    assert "3000 ticks (3.000 s of 3.000 s)" in proc.stdout and "completed" in proc.stdout
    two, one = _summary_lines(proc.stdout), _summary_lines(embedded)
    assert len(one) == 4 and "peak-to-peak" in one["tracking error vs encoder"]
    assert two == one
    assert "frames lost 0 (stale 0) | malformed 0 | unknown 0" in proc.stdout
    probe = SdoProbe(config)
    try:
        probe.preoperational()
        assert probe.upload(DRIVE, 0x1000) & 0xFFFF == 0x0192
        assert probe.upload(ENCODER, 0x1000) & 0xFFFF == 0x0196
        # the mapping the rig wrote: drive RPDO1 = controlword + voltage command, TPDO1 = statusword +
        # voltage actual; the encoder's fixed TPDO1 = position; transmission types 255 / 1 / 1
        assert [probe.upload(DRIVE, 0x1600, s) for s in range(3)] == [2, 0x60400010, 0x20100010]
        assert [probe.upload(DRIVE, 0x1A00, s) for s in range(3)] == [2, 0x60410010, 0x20110010]
        assert [probe.upload(ENCODER, 0x1A00, s) for s in range(2)] == [1, 0x60040020]
        assert probe.upload(DRIVE, 0x1400, 2) == 255 and probe.upload(DRIVE, 0x1800, 2) == 1
        assert probe.upload(ENCODER, 0x1800, 2) == 1
        assert probe.upload(DRIVE, 0x1400, 1) == 0x220 and probe.upload(ENCODER, 0x1800, 1) == 0x190
        assert probe.upload(DRIVE, 0x1016, 1) == (0x01 << 16) | 25 and probe.upload(DRIVE, 0x6007) == 2
        assert probe.upload(DRIVE, 0x6061) == 0xFF                 # −1 as INTEGER8
    finally:
        probe.close()
    assert dev.stop() == 0, dev.output


def test_an_eds_with_another_mapping_works_unchanged(tmp_path, device) -> None:
    config = _variant_eds(tmp_path)
    for stem, edits in (("control", {"loop": GUEST_LOOP}), ("cia402", GUEST_CIA402)):
        import yaml
        path = config / f"{stem}.yaml"
        data = yaml.safe_load(path.read_text())
        for k, v in edits.items():
            data[k] = {**data.get(k, {}), **v} if isinstance(v, dict) else v
        path.write_text(yaml.safe_dump(data, sort_keys=False))
    dev = device("sim", config)
    proc = _rig_cli(config, "0.3")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "completed" in proc.stdout and "frames lost 0 (stale 0) | malformed 0 | unknown 0" in proc.stdout
    probe = SdoProbe(config)
    try:
        probe.preoperational()
        assert probe.upload(ENCODER, 0x1801, 1) == 0x3A5 and probe.upload(ENCODER, 0x1800, 1) & 0x80000000
        assert probe.upload(DRIVE, 0x1401, 1) == 0x333 and probe.upload(DRIVE, 0x1801, 1) == 0x2B7
        # the drive's TPDO2 map is fixed in this EDS (voltage actual first): kept, and decoded as read back
        assert [probe.upload(DRIVE, 0x1A01, s) for s in range(3)] == [2, 0x20110010, 0x60410010]
        assert [probe.upload(DRIVE, 0x1601, s) for s in range(3)] == [2, 0x60400010, 0x20100010]
    finally:
        probe.close()
    assert dev.stop() == 0, dev.output


def test_a_refusing_drive_is_exit_1_within_startup_timeout_naming_its_state(tmp_path, device) -> None:
    config = config_dir_copy(tmp_path, control={"loop": {**GUEST_LOOP, "startup_timeout": 20.0}},
                             cia402={**GUEST_CIA402, "simulated": {"behaviour": "refuse_enable"}})
    dev = device("sim", config)
    t0 = time.monotonic()
    rig = ForkedRig(["run", "--iface", IFACE, "--hardware", "cia402", "--clock", "sim", "--duration", "3",
                     "--config", str(config), "--quiet", "--no-log"], tmp_path)
    code = rig.wait()
    took = time.monotonic() - t0
    out = rig.stdout + rig.stderr
    assert code == 1, out
    assert "drive did not reach operation enabled within loop.startup_timeout 20 s: it stays in " \
           "'switch on disabled' (statusword 0x0240)" in out, out
    assert "Traceback" not in out
    # boot-up, set-up and the walk each have the startup timeout; the walk is what ran out
    assert took < 3 * 20.0 + 30.0, took
    assert dev.stop() == 0, dev.output


@pytest.mark.parametrize("check, line", [
    # the bring-up direction check (on by default) stops it before the loop's first tick
    ("true", "no motion: the encoder counted +0 (fewer than 3) within 0.1 s of a +2 V pulse; the drive reports "
             "+0.000 V applied: the drive is not applying the voltage"),
    # without it, the loop's applied-voltage check does
    ("false", "drive does not apply the command: it reports +0.000 V"),
])
def test_a_silent_drive_is_exit_1(tmp_path, device, check: str, line: str) -> None:
    config = _config(tmp_path, simulated={"behaviour": "silent"})
    dev = device("sim", config)
    rig = ForkedRig(["run", "--iface", IFACE, "--hardware", "cia402", "--clock", "sim", "--duration", "3",
                     "--config", str(config), "--quiet", "--no-log", "--set", f"direction_check.enabled={check}"],
                    tmp_path)
    code = rig.wait()
    out = rig.stdout + rig.stderr
    assert code == 1, out
    assert line in out, out
    assert dev.stop() == 0, dev.output


RT_PERIOD = 0.01


def test_sigkill_of_the_rig_the_drives_heartbeat_consumer_drops_it_to_zero(tmp_path, forked_device) -> None:
    """Real clock (a consumer times wall time): SIGKILL the rig mid-run; after 0x1016's T the simulated
    drive sends EMCY 0x8130 and, by 0x6007 = 2, disables its voltage: 0 V applied."""
    consumer_ms = 500
    config = config_dir_copy(
        tmp_path,
        # the run before the kill needs no encoder-loss or drive-status rows (KILL_LOOP, KILL_SAFETY:
        # tests/socketcan/test_two_process.py says why)
        control={"loop": {"period": RT_PERIOD, "encoder_timeout": 0.8 * RT_PERIOD, "startup_timeout": 60.0,
                          **KILL_LOOP},
                 "controller": {"feedback": False}, "sensing": {"filter_cutoff_hz": 0.2 / RT_PERIOD},
                 "safety": {"angle_limit": 3.0, **KILL_SAFETY}, "direction_check": {"enabled": False}},
        cia402={**GUEST_CIA402, "master_heartbeat_ms": 100, "drive": {"consumer_timeout_ms": consumer_ms}})
    dev = forked_device(["--iface", IFACE, "--hardware", "cia402", "--clock", "real", "--config", str(config)])
    mon = open_bus(IFACE, can_filters=[{"can_id": c, "can_mask": 0x7FF, "extended": False}
                                       for c in (0x701, 0x1A0, 0xA0)])
    rig = ForkedRig(["run", "--iface", IFACE, "--hardware", "cia402", "--clock", "real", "--duration", "600",
                     "--config", str(config), "--quiet", "--no-log"], tmp_path)
    probe = None
    last_hb = None
    try:
        first = True
        while True:                          # the drive reports operation enabled and a non-zero voltage
            # a stop before the kill (the rig's own reason, or the drive's consumer) says which, at once
            m = rig.recv_first(mon) if first else rig.recv_alive(mon, "the drive's voltage before the kill", dev)
            first = False
            if m.arbitration_id == 0x701:
                last_hb = m.timestamp
            elif m.arbitration_id == 0xA0:
                pytest.fail(f"the drive sent EMCY 0x{struct.unpack_from('<H', m.data)[0]:04X} before the kill; "
                            f"rig alive: {rig.proc.is_alive()}; rig: {rig.stdout}{rig.stderr}; device: {dev.output}")
            elif m.arbitration_id == 0x1A0:
                sw, mv = struct.unpack_from("<Hh", m.data)
                if sm.decode_state(sw) == sm.OPERATION_ENABLED and abs(mv) > 10:
                    break
        rig.proc.kill()                      # SIGKILL: no shutdown RPDO, no NMT stop
        rig.proc.join(RECV_TIMEOUT)
        assert rig.proc.exitcode == -signal.SIGKILL
        while True:
            m = mon.recv(RECV_TIMEOUT + consumer_ms / 1000)
            assert m is not None, "no EMCY from the drive after the rig was killed"
            if m.arbitration_id == 0x701:
                last_hb = m.timestamp
            elif m.arbitration_id == 0xA0:
                assert struct.unpack_from("<H", m.data)[0] == 0x8130
                break
        assert last_hb is not None and m.timestamp - last_hb >= consumer_ms / 1000
        probe = SdoProbe(config)
        sw = probe.upload(DRIVE, 0x6041)
        assert sm.decode_state(sw) == sm.SWITCH_ON_DISABLED, hex(sw)
        assert probe.upload(DRIVE, 0x2011) == 0                    # voltage actual: 0 mV
    finally:
        if rig.proc.is_alive():
            rig.proc.kill()
        if probe is not None:
            probe.close()
        mon.shutdown()
    assert dev.stop() == 0, dev.output


def test_kernel_sync_paces_the_loop_from_the_broadcast_manager(tmp_path, device) -> None:
    """loop.sync_source: kernel with the cia402 profile, as tests/socketcan/test_two_process.py's test of
    the same name for rig_nodes: SocketCAN's BCM sends the 1..240 SYNC sequence after the SDO bring-up,
    the rig paces itself on the SYNCs it receives and reports their period as seen on the bus."""
    period = 0.05        # the emulated guest needs ~10 ms per tick; the BCM does not wait for it
    config = config_dir_copy(
        tmp_path,
        control={"loop": {"period": period, "encoder_timeout": 0.8 * period, "startup_timeout": 60.0,
                          "max_missed_in_row": 50, "sync_source": "kernel"},
                 "controller": {"feedback": False},
                 "sensing": {"filter_cutoff_hz": 0.2 / period, "velocity_cutoff_hz": 0.2 / period},
                 "safety": {"angle_limit": 3.0, "applied_mismatch_ticks": 1000, "drive_silent_ticks": 1000},
                 "direction_check": {"enabled": False}},     # (about SYNC pacing)
        cia402={**GUEST_CIA402, "master_heartbeat_ms": 100, "drive": {"consumer_timeout_ms": 2000}})
    sync_id = load_config(config).with_hardware("cia402").hardware_config.sync_cob_id
    dev = device("real", config)
    mon = open_bus(IFACE, can_filters=[{"can_id": sync_id, "can_mask": 0x7FF, "extended": False}])
    rig = ForkedRig(["run", "--iface", IFACE, "--hardware", "cia402", "--clock", "real", "--duration", "3",
                     "--config", str(config), "--quiet", "--no-log"], tmp_path)
    try:
        code = rig.wait()
        out = rig.stdout
        print(out)
        assert code == 0, out + rig.stderr
        assert "clock real, 60 ticks (3.000 s of 3.000 s)" in out and "completed" in out, out
        # the SDO bring-up sends no SYNC: every SYNC on the bus is the BCM's counter sequence
        assert_kernel_sync_as_monitored(out, [msg for msg in iter(lambda: mon.recv(0.0), None)
                                              if len(msg.data) == 1])
    finally:
        mon.shutdown()
    assert dev.stop() == 0, dev.output


def test_rig_probe_against_sim_device_is_ready_and_a_missing_node_is_exit_1(device, tmp_path) -> None:
    """`rig probe` as its own process against `sim-device --hardware cia402` on vcan0 (issue 24)."""
    cfg = _config(tmp_path / "a")
    dev = device("real", cfg)
    probe = [sys.executable, "-m", "rig.cli", "probe", "--iface", IFACE, "--hardware", "cia402", "--nodes", "16-32"]
    done = subprocess.run([*probe, "--config", str(cfg)], cwd=ROOT, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT)
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.splitlines()[-1] == f"ready for `rig run --hardware cia402 --iface {IFACE}`"
    assert "CiA 406 encoder (multi-turn absolute rotary)" in done.stdout and "rig CiA 402 drive" in done.stdout
    moved = _config(tmp_path / "b", drive={"node": 0x21})
    done = subprocess.run([*probe, "--config", str(moved)], cwd=ROOT, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT)
    blockers = [ln for ln in done.stdout.splitlines() if ln.startswith("blocker:")]
    assert done.returncode == 1 and len(blockers) == 1 and "drive (node 0x21)" in blockers[0], done.stdout
    assert dev.proc.poll() is None
    assert dev.stop() == 0, dev.output
