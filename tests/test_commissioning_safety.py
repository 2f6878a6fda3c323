"""Commissioning a cia402 bench safely: the master heartbeat on wall time on an external bus (and on
simulated ticks on the embedded device), the encoder's zero at rest, the identity pin, and the
drive's safety objects 0x1016/0x6007 with their stated opt-out."""
from __future__ import annotations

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
        result, left, device = _external_run(cfg, f"hb-ext-{hardware}")
        assert device.last_master_hb is not None or device.master_lost_at is None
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


def test_a_cia402_lockstep_rerun_is_identical_frames_included(capsys, tmp_path) -> None:
    """The bring-up's master heartbeat on the embedded device is no longer timed by how long the SDO
    waits took: a rerun gives the same frames, not only the same tick rows."""
    session = tmp_path / "c.mcap"
    assert main(["run", "--hardware", "cia402", "--clock", "sim", "--duration", "0.5", "--out", str(session)]) == 0
    capsys.readouterr()
    code = main(["replay", str(session), "--rerun"])
    out = capsys.readouterr().out
    assert code == 0 and f"rerun of {session}: identical" in out, out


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
