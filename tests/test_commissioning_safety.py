"""Commissioning a cia402 bench safely: the master heartbeat on wall time on an external bus (and on
simulated ticks on the embedded device), the encoder's zero at rest, the identity pin, and the
drive's safety objects 0x1016/0x6007 with their stated opt-out."""
from __future__ import annotations

import math
import re

import can
import pytest

from rig import runner
from rig.cli import main
from rig.config.load import load_config
from rig.control.loop import ControlLoop
from rig.drivers.bus import open_bus
from rig.drivers.canopen_ids import STATE_OPERATIONAL, heartbeat_id
from rig.drivers.system import WallHeartbeat
from rig.sim_device.runner import DeviceRunner, device_filters
from tests.helpers import config_dir_copy

RUN = ["run", "--hardware", "cia402", "--clock", "sim", "--no-log"]


class HeartbeatSpy:
    """Every WallHeartbeat started in a run: the python-can task it got from the bus, and whether
    the run stopped it."""

    def __init__(self, monkeypatch) -> None:
        self.started: list[tuple[WallHeartbeat, object, object]] = []   # (heartbeat, task, bus)
        original = WallHeartbeat.start

        def start(hb: WallHeartbeat, state: int) -> None:
            original(hb, state)
            self.started.append((hb, hb.task, hb.bus))
        monkeypatch.setattr(WallHeartbeat, "start", start)


def _cia402(tmp_path, **edits) -> object:
    d = config_dir_copy(tmp_path, **edits)
    return load_config(d).with_hardware("cia402").replace(loop={"clock": "sim", "duration": 0.3})


def _external_run(cfg, channel: str):
    """The rig on `--iface virtual:CH` with the simulated devices serving CH from their own thread."""
    with runner.rig_bus(cfg, f"virtual:{channel}") as bus:
        loop = ControlLoop(cfg, bus, external_bus=runner.is_external(f"virtual:{channel}"))
        dev_bus = open_bus(f"virtual:{channel}", can_filters=device_filters(cfg.hardware_config, "cia402"))
        device = DeviceRunner(dev_bus, cfg.hardware_config, cfg.plant, cfg.sim, "sim", cfg.control.loop.period,
                              profile="cia402").start()
        try:
            result = loop.run()
            periodic_left = list(getattr(bus, "_periodic_tasks", []))
        finally:
            device.stop()
            dev_bus.shutdown()
    return result, periodic_left, device.device


@pytest.mark.parametrize("hardware", ["cia402", "rig_nodes"])
def test_on_an_external_bus_the_master_heartbeat_is_the_bus_s_periodic_task_stopped_at_the_end(
        tmp_path, monkeypatch, hardware) -> None:
    spy = HeartbeatSpy(monkeypatch)
    if hardware == "cia402":
        cfg = _cia402(tmp_path)
        cob, period = heartbeat_id(cfg.hardware_config.master_node), cfg.hardware_config.master_heartbeat_ms / 1000
        result, left, _device = _external_run(cfg, f"hb-ext-{hardware}")
    else:
        cfg = load_config().replace(loop={"clock": "sim", "duration": 0.3})
        cob, period = cfg.layout.master_heartbeat.cob_id, cfg.layout.spec.heartbeat_period_ms / 1000
        channel = f"hb-ext-{hardware}"
        with runner.rig_bus(cfg, f"virtual:{channel}") as bus:
            loop = ControlLoop(cfg, bus, external_bus=True)
            dev_bus = open_bus(f"virtual:{channel}", can_filters=device_filters(cfg.layout))
            dev = DeviceRunner(dev_bus, cfg.layout, cfg.plant, cfg.sim, "sim", cfg.control.loop.period).start()
            try:
                result = loop.run()
                left = list(bus._periodic_tasks)
            finally:
                dev.stop()
                dev_bus.shutdown()
    assert result.exit_code == 0, result.reason
    assert len(spy.started) == 1
    hb, task, _bus = spy.started[0]
    assert isinstance(task, can.broadcastmanager.CyclicSendTaskABC)
    assert task.messages[0].arbitration_id == cob and bytes(task.messages[0].data) == bytes((STATE_OPERATIONAL,))
    assert task.period == pytest.approx(period)
    assert hb.task is None and left == []          # stopped by the stop sequence, before the bus shut down


@pytest.mark.parametrize("hardware", ["cia402", "rig_nodes"])
def test_on_the_embedded_device_the_master_heartbeat_stays_on_simulated_ticks(capsys, monkeypatch, hardware) -> None:
    spy = HeartbeatSpy(monkeypatch)
    for iface in ([], ["--iface", "embedded:virtual"]):
        code = main(["run", "--hardware", hardware, "--clock", "sim", "--no-log", "--quiet", "--duration", "0.2", *iface])
        assert code == 0, capsys.readouterr()
    assert spy.started == []
    assert not runner.is_external(None) and not runner.is_external("embedded") \
        and not runner.is_external("embedded:virtual")
    assert runner.is_external("vcan0") and runner.is_external("virtual:bench")


def test_a_wall_time_consumer_loses_a_tick_timed_master_on_a_slow_host(capsys, tmp_path) -> None:
    """Why the external bus needs the wall-time heartbeat: the embedded device with its consumer on
    wall time (sim.yaml master_heartbeat_clock: wall) and each SYNC taking 20 ms of wall time gets the
    master heartbeat every 50 ticks = 1 s of wall time, past its 300 ms consumer time: EMCY 0x8130.
    (Each SYNC sleeps at least 20 ms, so the trip cannot fail to happen.)"""
    d = config_dir_copy(tmp_path, sim={"master_heartbeat_clock": "wall", "sync_delay_s": 0.02},
                        cia402={"master_heartbeat_ms": 50, "drive": {"consumer_timeout_ms": 300}})
    code = main([*RUN, "--config", str(d), "--duration", "0.2"])
    out = capsys.readouterr().out
    first = out.splitlines()[0]
    assert code == 1, out
    # the drive's abort option (0x6007 = 2: disable voltage) shows in its status or its EMCY first
    assert "EMCY 0x8130" in first or "drive left operation enabled" in first, first
    ticks = int(re.search(r"clock sim, (\d+) ticks", first).group(1))
    assert ticks < 50, first                   # before the first tick-timed heartbeat


def test_the_wall_time_settings_are_refused_by_the_rig_nodes_device(capsys, tmp_path) -> None:
    d = config_dir_copy(tmp_path, sim={"master_heartbeat_clock": "wall"})
    code = main(["run", "--clock", "sim", "--no-log", "--duration", "0.1", "--config", str(d)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "master_heartbeat_clock" in err[0] and "cia402" in err[0], err


def test_a_cia402_session_from_before_encoder_zero_reruns_identically(capsys, tmp_path) -> None:
    """tests/data/old_session_b49fe78_cia402.mcap: `rig run --hardware cia402 --clock sim --duration 1`
    at b49fe78, whose cia402.yaml has no encoder.zero: it zeroed at 0x6003, and reruns so (the rest
    watch's SYNCs and reads would change its frames)."""
    import shutil
    from pathlib import Path
    path = tmp_path / "old.mcap"
    shutil.copy(Path(__file__).resolve().parent / "data" / "old_session_b49fe78_cia402.mcap", path)
    code = main(["replay", str(path), "--rerun"])
    out = capsys.readouterr()
    assert code == 0, out.out + out.err
    assert f"rerun of {path}: identical — 1000 ticks" in out.out, out.out


# ---- encoder.zero

def _eds_value(path, index: int, sub: int | None = None) -> int:
    section = f"{index:04X}" + (f"sub{sub}" if sub is not None else "")
    return int(re.search(rf"(?m)^\[{section}\][^\[]*?DefaultValue=(\S+)", path.read_text()).group(1), 0)


def _pp(out: str) -> list[str]:
    return [ln for ln in out.splitlines() if "peak-to-peak" in ln]


@pytest.fixture(scope="module")
def baseline() -> list[str]:
    import contextlib
    import io
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
        assert main([*RUN, "--duration", "3"]) == 0
    lines = _pp(buf.getvalue())
    assert len(lines) == 2
    return lines


def test_zero_rest_is_the_still_pendulum_s_count_and_preset_is_0x6003(capsys, tmp_path) -> None:
    """The simulated pendulum held by Coulomb friction at 0.01 rad (gravity's torque there, 2 mN m,
    is below the 50 mN m of friction), so it is still, off the encoder's preset: rest takes that count
    as θ = 0, preset takes 0x6003."""
    d = config_dir_copy(tmp_path, sim={"initial_angle": 0.01, "plant": {"coulomb": 0.05}})
    counts = math.floor(0.01 / (2 * math.pi / 4000))             # the simulator's quantiser: floor
    total = _eds_value(d / "eds/encoder.eds", 0x6002)
    preset = _eds_value(d / "eds/encoder.eds", 0x6003)
    session = tmp_path / "rest.mcap"
    # (no direction check: the friction that holds the pendulum off the preset also holds it against
    # the check's 2 V doublet, which then, rightly, sees no motion)
    code = main(["run", "--hardware", "cia402", "--clock", "sim", "--duration", "0.2", "--config", str(d),
                 "--set", "direction_check.enabled=false",
                 "--out", str(session)])
    out = capsys.readouterr().out
    assert code == 0, out
    rest = int(re.search(r"bring-up: encoder zero: rest, 0x6004 = (\d+) with the pendulum still for 0.5 s", out)
               .group(1))
    assert rest in ((preset + counts) % total, (preset - counts) % total) and counts == 6, out
    from rig.session.reader import load_session
    s = load_session(session)
    assert [e["data"] for e in s.events if e["kind"] == "bring_up_zero"] == [{"mode": "rest", "count": rest}]
    assert abs(s.ticks["theta_raw"][0]) < 1e-12 and abs(s.ticks["theta_true"][0] - 0.01) < 1e-6
    (d / "cia402.yaml").write_text((d / "cia402.yaml").read_text().replace("zero: rest", "zero: preset"))
    code = main([*RUN, "--duration", "0.2", "--config", str(d), "--set", "direction_check.enabled=false"])
    out = capsys.readouterr().out
    assert code == 0 and f"bring-up: encoder zero: preset, 0x6003 = {preset}" in out, out


def test_zero_rest_on_a_swinging_pendulum_is_one_line_exit_1(capsys, tmp_path) -> None:
    d = config_dir_copy(tmp_path, sim={"initial_angle": 0.1}, control={"loop": {"startup_timeout": 1.0}})
    code = main([*RUN, "--duration", "0.2", "--config", str(d)])
    first = capsys.readouterr().out.splitlines()[0]
    assert code == 1, first
    assert ("0 ticks" in first and "bring-up: encoder (node 0x10) 0x6004 still changing after 1.5 s" in first
            and "encoder.zero: preset" in first), first


def test_zero_rest_gives_the_preset_numbers_when_the_pendulum_hangs_at_the_preset(capsys, baseline, tmp_path) -> None:
    d = config_dir_copy(tmp_path)
    (d / "cia402.yaml").write_text((d / "cia402.yaml").read_text().replace("zero: rest", "zero: preset"))
    code = main([*RUN, "--duration", "3", "--config", str(d)])
    out = capsys.readouterr().out
    assert code == 0 and _pp(out) == baseline, out


# ---- identity pin

@pytest.mark.parametrize("role,key,sub", [("drive", "vendor", 1), ("encoder", "product", 2)])
def test_a_pinned_identity_that_differs_is_one_line_in_run_and_probe(capsys, tmp_path, role, key, sub) -> None:
    d = config_dir_copy(tmp_path)
    found = _eds_value(d / f"eds/{role}.eds", 0x1018, sub)      # what the simulated device serves
    want = found ^ 0x00A5A5A5
    d = config_dir_copy(tmp_path / "x", cia402={role: {"identity": {key: want}}})
    node = {"drive": 0x20, "encoder": 0x10}[role]
    line = (f"{role} (node 0x{node:02X}) identity 0x1018:{sub:02X} {key}: expected 0x{want:08X} "
            f"(cia402.yaml {role}.identity.{key}), found 0x{found:08X}")
    code = main([*RUN, "--duration", "0.2", "--config", str(d)])
    first = capsys.readouterr().out.splitlines()[0]
    assert code == 1 and f"bring-up: {line}: not the device this config was written for" in first, first
    code = main(["probe", "--hardware", "cia402", "--config", str(d)])
    out = capsys.readouterr().out
    assert code == 1
    assert len([ln for ln in out.splitlines() if line in ln]) == 1, out


def test_a_pinned_identity_that_matches_runs_and_says_so(capsys, tmp_path) -> None:
    d = config_dir_copy(tmp_path)
    vendor, product = _eds_value(d / "eds/drive.eds", 0x1018, 1), _eds_value(d / "eds/drive.eds", 0x1018, 2)
    d = config_dir_copy(tmp_path / "x", cia402={"drive": {"identity": {"vendor": vendor, "product": product}}})
    code = main([*RUN, "--duration", "0.2", "--config", str(d)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert f"bring-up: drive identity as pinned: vendor 0x{vendor:08X}, product 0x{product:08X}" in out
    assert main(["probe", "--hardware", "cia402", "--config", str(d)]) == 0


# ---- 0x1016 / 0x6007 and the opt-out

def _without(text: str, index: int) -> str:
    sections = re.split(r"(?m)^(?=\[)", text)
    out = "".join(s for s in sections if not re.match(rf"\[{index:04X}(sub[0-9A-Fa-f]+)?\]", s))
    return re.sub(rf"(?m)^\d+=0x{index:04X}\n", "", out)


@pytest.mark.parametrize("index", [0x1016, 0x6007])
def test_an_absent_safety_object_is_refused_in_one_line_without_an_opt_out(capsys, tmp_path, index) -> None:
    d = config_dir_copy(tmp_path)
    eds = d / "eds/drive.eds"
    eds.write_text(_without(eds.read_text(), index))
    code = main([*RUN, "--duration", "0.2", "--config", str(d)])
    first = capsys.readouterr().out.splitlines()[0]
    sub = 1 if index == 0x1016 else 0
    assert code == 1 and f"bring-up: drive (node 0x20) 0x{index:04X}:{sub:02X} is not in {eds}" in first, first
    assert main(["probe", "--hardware", "cia402", "--config", str(d)]) == 1
    assert f"drive (node 0x20) 0x{index:04X}:{sub:02X} is not in {eds}" in capsys.readouterr().out


def test_the_opt_out_runs_without_0x1016_and_0x6007_and_is_printed_and_recorded(capsys, tmp_path, baseline) -> None:
    reason = "bench drive without a CANopen consumer; the lab's e-stop relay cuts its supply"
    d = config_dir_copy(tmp_path, cia402={"drive": {"safety_opt_out": {"reason": reason}}})
    eds = d / "eds/drive.eds"
    eds.write_text(_without(_without(eds.read_text(), 0x1016), 0x6007))
    session = tmp_path / "o.mcap"
    code = main(["run", "--hardware", "cia402", "--clock", "sim", "--duration", "3", "--config", str(d),
                 "--out", str(session)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert _pp(out) == baseline
    assert (f"bring-up: drive safety opt-out (reason: {reason}): 0x1016 and 0x6007 absent from the drive's EDS"
            in out), out
    from rig.session.reader import load_session
    events = [e["data"] for e in load_session(session).events if e["kind"] == "safety_opt_out"]
    assert events == [{"reason": reason, "absent": ["0x1016", "0x6007"]}]
    assert main(["probe", "--hardware", "cia402", "--config", str(d)]) == 0
    assert f"drive.safety_opt_out (reason: {reason})" in capsys.readouterr().out


@pytest.mark.parametrize("reason", ["", "   "])
def test_an_opt_out_with_an_empty_reason_is_refused(capsys, tmp_path, reason) -> None:
    d = config_dir_copy(tmp_path, cia402={"drive": {"safety_opt_out": {"reason": reason}}})
    code = main([*RUN, "--duration", "0.2", "--config", str(d)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "cia402.yaml" in err[0] and "safety_opt_out" in err[0] and "empty reason" in err[0], err
