"""The --iface forms, python-can's configuration, and lockstep over a bus with a separate device."""
from __future__ import annotations

import numpy as np
import pytest

from rig.drivers.bus import BusOpenError, IfaceSpec, open_bus, parse_iface, resolve_iface
from rig import runner
from rig.control.loop import ControlLoop
from rig.sim_device.runner import DeviceRunner, device_filters
from tests.helpers import lockstep_config


@pytest.mark.parametrize("text, spec", [
    ("vcan0", IfaceSpec("socketcan", "vcan0")),
    ("can0", IfaceSpec("socketcan", "can0")),
    ("socketcan:can1", IfaceSpec("socketcan", "can1")),
    ("virtual", IfaceSpec("virtual", "rig")),
    ("virtual:bench", IfaceSpec("virtual", "bench")),
    ("pcan:PCAN_USBBUS1", IfaceSpec("pcan", "PCAN_USBBUS1")),
    ("slcan:/dev/ttyACM0@1000000", IfaceSpec("slcan", "/dev/ttyACM0@1000000")),
    ("canrc", IfaceSpec(None, None)),
    (None, IfaceSpec(None, None)),
])
def test_iface_forms(text, spec) -> None:
    assert parse_iface(text) == spec


@pytest.mark.parametrize("text", ["udp_multicast", "udp_multicast:239.74.163.2"])
def test_udp_multicast_is_refused(text) -> None:
    with pytest.raises(BusOpenError, match="udp_multicast interface is not supported"):
        parse_iface(text)


@pytest.fixture
def no_python_can_config(tmp_path, monkeypatch):
    """An empty HOME and no CAN_* variables: python-can finds no configuration."""
    monkeypatch.setenv("HOME", str(tmp_path))
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    return tmp_path


def test_canrc_is_read_the_python_can_way(no_python_can_config) -> None:
    (no_python_can_config / ".canrc").write_text("[default]\ninterface = virtual\nchannel = from-canrc\n")
    assert resolve_iface("canrc") == IfaceSpec("virtual", "from-canrc")
    assert resolve_iface(None, fallback="vcan0") == IfaceSpec("virtual", "from-canrc")
    bus = open_bus("canrc")
    try:
        assert bus.channel_info.endswith("from-canrc")
    finally:
        bus.shutdown()


def test_without_python_can_config(no_python_can_config) -> None:
    assert resolve_iface(None, fallback="vcan0") == IfaceSpec("socketcan", "vcan0")
    with pytest.raises(BusOpenError, match="names none; give --iface"):
        resolve_iface("canrc")


def test_environment_config_and_its_udp_multicast_refused(no_python_can_config, monkeypatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "env-chan")
    assert resolve_iface("canrc") == IfaceSpec("virtual", "env-chan")
    monkeypatch.setenv("CAN_INTERFACE", "udp_multicast")
    with pytest.raises(BusOpenError, match="python-can configuration: python-can's udp_multicast"):
        resolve_iface("canrc")


def test_unopenable_bus_is_one_line(no_python_can_config) -> None:
    with pytest.raises(BusOpenError, match=r"^cannot open CAN bus nosuchiface:x: ") as ei:
        open_bus("nosuchiface:x")
    assert "\n" not in str(ei.value)


def test_lockstep_through_a_bus_to_a_separately_started_device_matches_embedded() -> None:
    """The rig on `--iface virtual:CH`, the device serving CH from its own thread, started after the rig
    opened its bus: the start-up handshake (NMT reset → boot-up) and the end-of-run wait make the
    records identical to the embedded inline run's, bit for bit."""
    cfg = lockstep_config(duration=1.0, scheme="foh")
    embedded = runner.run(cfg)
    channel = "test-separate-device"
    with runner.rig_bus(cfg, f"virtual:{channel}") as bus:
        loop = ControlLoop(cfg, bus)
        dev_bus = open_bus(f"virtual:{channel}", can_filters=device_filters(cfg.layout))
        device = DeviceRunner(dev_bus, cfg.layout, cfg.plant, cfg.sim, "sim", cfg.control.loop.period).start()
        try:
            result = loop.run()
        finally:
            device.stop()
            dev_bus.shutdown()
    assert result.exit_code == 0, result.reason
    assert result.counters.missed_samples == 0 and result.counters.stale_samples == 0
    for name in ("theta_raw", "theta_true", "sensed", "velocity", "v_a", "v_applied", "error"):
        assert np.array_equal(result.records[name], embedded.records[name], equal_nan=True), name
    assert np.all(np.isfinite(result.records["theta_true"][:result.records.n]))


def test_no_device_on_the_bus_is_a_clear_start_up_stop() -> None:
    cfg = lockstep_config(duration=1.0).replace(loop={"startup_timeout": 0.2})
    with runner.rig_bus(cfg, "virtual:test-nobody-there") as bus:
        result = ControlLoop(cfg, bus).run()
    assert result.exit_code == 1 and result.counters.ticks == 0
    assert result.reason.startswith("no boot-up from encoder (node 0x10), amplifier (node 0x20) within "
                                    "loop.startup_timeout 0.2 s")


# ---- opening SocketCAN fails: one line that says what is wrong and how to fix it

def _socketcan_fails(monkeypatch, exc: BaseException) -> None:
    import can

    def fail(*args, **kwargs):
        raise exc
    monkeypatch.setattr(can, "Bus", fail)


def test_kernel_without_socketcan_says_so_with_the_vcan_setup() -> None:
    """This kernel really has no AF_CAN: the real error, not a mock (skips where SocketCAN exists)."""
    import socket
    if hasattr(socket, "AF_CAN"):
        try:
            socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
            pytest.skip("this kernel has SocketCAN")
        except OSError:
            pass
    with pytest.raises(BusOpenError) as info:
        open_bus("vcan0")
    msg = str(info.value)
    assert "\n" not in msg
    assert "this kernel has no SocketCAN" in msg and "sudo modprobe vcan; sudo ip link add dev vcan0 type vcan" in msg
    assert "without --iface" in msg


def test_no_socketcan_mocked(monkeypatch) -> None:
    import errno
    _socketcan_fails(monkeypatch, OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol"))
    with pytest.raises(BusOpenError, match=r"^cannot open can0: this kernel has no SocketCAN .*modprobe vcan"):
        open_bus("can0")


@pytest.mark.parametrize("iface, expect", [
    ("vcan3", r"^no CAN interface vcan3 in this kernel \(ENODEV\): `sudo modprobe vcan; sudo ip link add dev vcan3 "
              r"type vcan; sudo ip link set up vcan3`, or `rig run` without --iface"),
    ("can0", r"^no CAN interface can0 in this kernel \(ENODEV\): `check the adapter is plugged in"),
])
def test_interface_not_found(monkeypatch, iface, expect) -> None:
    import errno
    _socketcan_fails(monkeypatch, OSError(errno.ENODEV, "No such device"))
    with pytest.raises(BusOpenError, match=expect):
        open_bus(iface)


@pytest.mark.parametrize("code", ["EPERM", "EACCES"])
def test_permission_denied(monkeypatch, code) -> None:
    import errno
    _socketcan_fails(monkeypatch, OSError(getattr(errno, code), "Operation not permitted"))
    with pytest.raises(BusOpenError, match=rf"^permission denied opening CAN interface can0 \({code}\): raw CAN "
                                           r"sockets are blocked .*--network host"):
        open_bus("can0")


def test_interface_down_at_open(monkeypatch, tmp_path) -> None:
    """The bind succeeds on a down link (the kernel allows it); the link's IFF_UP flag says it is down."""
    import can
    from rig.drivers import bus as bus_mod
    closed = []

    class FakeBus:
        def shutdown(self) -> None:
            closed.append(True)
    monkeypatch.setattr(can, "Bus", lambda **kw: FakeBus())
    monkeypatch.setattr(bus_mod, "SYSFS_NET", tmp_path)
    (tmp_path / "can0").mkdir()
    (tmp_path / "can0" / "flags").write_text("0x1080\n")       # IFF_NOARP | IFF_ECHO, not IFF_UP
    with pytest.raises(BusOpenError, match=r"^CAN interface can0 is down: bring it up with `sudo ip link set can0 "
                                           r"type can bitrate 1000000 restart-ms 100; sudo ip link set up can0`"):
        open_bus("can0")
    assert closed == [True]
    (tmp_path / "can0" / "flags").write_text("0x10c1\n")       # IFF_UP | IFF_RUNNING
    assert isinstance(open_bus("can0"), FakeBus)


def test_interface_down_errno(monkeypatch) -> None:
    import errno
    _socketcan_fails(monkeypatch, OSError(errno.ENETDOWN, "Network is down"))
    with pytest.raises(BusOpenError, match=r"^CAN interface vcan0 is down: bring it up with `sudo ip link set up vcan0`"):
        open_bus("vcan0")


def test_rig_run_prints_the_one_line(monkeypatch, capsys) -> None:
    import errno
    from rig.cli import main
    _socketcan_fails(monkeypatch, OSError(errno.ENODEV, "No such device"))
    assert main(["run", "--iface", "vcan7", "--clock", "sim", "--duration", "1", "--no-log", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("rig: no CAN interface vcan7") and err.count("\n") == 1
