"""Polarity, configured and checked (issue 24 items 3 and 4): rig.yaml ``encoder.direction``, the
simulator's ``encoder_mounting``, the bring-up direction check and ``rig probe --direction``.

The simulated encoders count from the physics (a normally mounted encoder counts up as θ grows;
the CiA 406 one applies its code-sequence bit as a device does), never through the rig's reading,
so a wrong convention on either side shows here as a refused or diverging run.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from rig.cli import main
from rig.config.load import load_config
from rig.control.loop import EXIT_FAULT, EXIT_OK
from rig.plant import PendulumParams
from rig.runner import run
from rig.sim_device.device import SimConfig
from rig.sim_device.profiles.cia402 import Device as Cia402Device
from tests.helpers import config_dir_copy

PROFILES = ("rig_nodes", "cia402")
REVERSED = "polarity reversed: the encoder counted -3 for a +2 V pulse; set encoder.direction: -1"
LINES = re.compile(r"^\s*tracking error vs .*$", re.M)


def _run_cli(capsys, hardware: str, *sets: str, duration: float = 3.0, config: Path | None = None) -> tuple[int, str]:
    argv = ["run", "--clock", "sim", "--no-log", "--quiet", "--hardware", hardware, "--duration", str(duration)]
    if config is not None:
        argv += ["--config", str(config)]
    for s in sets:
        argv += ["--set", s]
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out + out.err


def _lockstep(hardware: str, duration: float = 3.0, **sim: object):
    cfg = load_config(overrides={f"sim.{k}": v for k, v in sim.items()}).with_hardware(hardware)
    return cfg.replace(loop={"clock": "sim", "duration": duration})


# -- the default: the check is on, passes, and is recorded --
@pytest.mark.parametrize("hardware", PROFILES)
def test_the_default_bench_passes_the_check_before_the_first_tick(hardware: str) -> None:
    cfg = _lockstep(hardware)
    assert cfg.control.direction_check.enabled and cfg.encoder.direction == 1
    result = run(cfg)
    assert result.exit_code == EXIT_OK, result.reason
    dc = result.direction_check
    assert dc["outcome"] == "expected" and dc["counts"] == dc["encoder_counts"] >= 3, dc
    assert 0 < dc["after_s"] <= 0.1 and dc["applied_v"] == pytest.approx(2.0, abs=0.01)
    kinds = [kind for _, kind, _ in result.events]
    assert kinds.index("direction_check") < kinds.index("start")     # before the loop's first tick
    assert result.counters.ticks == 3000


# -- a reversed mounting: refused before the first control tick --
@pytest.mark.parametrize("hardware", PROFILES)
def test_a_reversed_mounting_is_refused_before_the_first_tick(capsys, hardware: str) -> None:
    code, out = _run_cli(capsys, hardware, "sim.encoder_mounting=reversed")
    assert code == EXIT_FAULT, out
    first = out.splitlines()[1] if out.startswith("rig run:") and "Ctrl-C" in out.splitlines()[0] else out
    assert f"0 ticks (0.000 s of 3.000 s) in" in out and out.count(REVERSED) == 1, out
    assert "angle limit" not in out and "Traceback" not in out, first
    assert "shutdown: " in out and "FAILED" not in out
    result = run(_lockstep(hardware, encoder_mounting="reversed"))
    assert result.exit_code == EXIT_FAULT and result.reason == REVERSED and result.counters.ticks == 0
    assert result.direction_check["outcome"] == "reversed"
    assert not any(kind == "start" for _, kind, _ in result.events)


@pytest.mark.parametrize("hardware", PROFILES)
def test_direction_minus_one_on_a_reversed_mounting_gives_the_normal_mountings_lines(capsys, hardware: str) -> None:
    code_n, normal = _run_cli(capsys, hardware)
    code_r, reversed_ = _run_cli(capsys, hardware, "sim.encoder_mounting=reversed", "encoder.direction=-1")
    assert code_n == code_r == EXIT_OK, (normal, reversed_)
    lines = LINES.findall(normal)
    assert len(lines) == 2 and LINES.findall(reversed_) == lines, (normal, reversed_)
    # and a direction of -1 on the normal mounting is refused, naming the fix
    code, out = _run_cli(capsys, hardware, "encoder.direction=-1")
    assert code == EXIT_FAULT
    assert ("polarity reversed: the encoder counted +3 for a +2 V pulse (encoder.direction is -1); "
            "set encoder.direction: 1") in out, out


def test_the_cia406_code_sequence_bit_is_seen_not_applied(tmp_path, capsys) -> None:
    """0x6000 bit 0 set on the device (its EDS default): the encoder counts the other way, the rig
    does not undo it, so the check refuses; encoder.direction -1 then runs the normal numbers, and
    the bring-up summary reports the bit."""
    d = config_dir_copy(tmp_path)
    eds = d / "eds" / "encoder.eds"
    text = eds.read_text()
    block = text.index("[6000]")
    head, tail = text[:block], text[block:]
    eds.write_text(head + tail.replace("DefaultValue=0x0000", "DefaultValue=0x0001", 1))
    code, out = _run_cli(capsys, "cia402", config=d)
    assert code == EXIT_FAULT and REVERSED in out, out
    code, flipped = _run_cli(capsys, "cia402", "encoder.direction=-1", config=d)
    assert code == EXIT_OK, flipped
    assert "encoder 0x6000 bit 0 = 1: counts increase counter-clockwise (reported, not applied" in flipped
    _, normal = _run_cli(capsys, "cia402")
    assert LINES.findall(flipped) == LINES.findall(normal) and len(LINES.findall(normal)) == 2


def test_the_simulated_cia406_encoder_counts_from_the_physics(tmp_path) -> None:
    """0x6004 against CiA 406 written out here: normal mounting, code sequence clear → preset +
    counts (clockwise = θ growing); bit set → preset − counts; reversed → the other way; detached
    → the preset; modulo the total range 0x6002."""
    cpr = 4000
    theta = 5.5 * 2 * math.pi / cpr                      # floor: 5 counts
    for bit in (0, 1):
        d = config_dir_copy(tmp_path / f"bit{bit}")
        eds = d / "eds" / "encoder.eds"
        text = eds.read_text()
        i = text.index("[6000]")
        eds.write_text(text[:i] + text[i:].replace("DefaultValue=0x0000", f"DefaultValue=0x000{bit}", 1))
        hw = load_config(d).with_hardware("cia402").hardware_config
        for mounting, sign in (("normal", 1), ("reversed", -1), ("detached", 0)):
            dev = Cia402Device(hw, PendulumParams(), SimConfig(initial_angle=theta, encoder_mounting=mounting),
                               "sim", 0.001, lambda m: None)
            total, preset = dev.encoder.od.get(0x6002), dev.encoder.od.get(0x6003)
            clockwise = sign * 5
            want = (preset + (-clockwise if bit else clockwise)) % total
            assert dev.live(0x6004, 0) == want, (bit, mounting)


# -- no motion: which of the two it is --
def test_a_drive_applying_nothing_is_no_motion_naming_the_drive(tmp_path) -> None:
    cfg = load_config(config_dir_copy(tmp_path, cia402={"simulated": {"behaviour": "silent"}}))
    cfg = cfg.with_hardware("cia402").replace(loop={"clock": "sim", "duration": 2.0})
    result = run(cfg)
    assert result.exit_code == EXIT_FAULT and result.counters.ticks == 0
    assert result.reason.startswith("direction check: no motion: the encoder counted +0 (fewer than 3) within "
                                    "0.1 s of a +2 V pulse; the drive reports +0.000 V applied: the drive is not "
                                    "applying the voltage"), result.reason
    assert result.direction_check["outcome"] == "no motion: drive not applying"
    assert result.shutdown.startswith("drive shut down")


@pytest.mark.parametrize("hardware", PROFILES)
def test_an_encoder_not_on_the_shaft_is_no_motion_naming_the_encoder(hardware: str) -> None:
    result = run(_lockstep(hardware, encoder_mounting="detached"))
    assert result.exit_code == EXIT_FAULT and result.counters.ticks == 0
    assert result.reason.startswith("direction check: no motion: the encoder counted +0 (fewer than 3) within "
                                    "0.1 s of a +2 V pulse, though the drive reports +2.000 V applied: the "
                                    "encoder is not on this shaft"), result.reason
    assert result.direction_check["outcome"] == "no motion: encoder not on this shaft"


def test_a_pendulum_that_does_not_come_to_rest_is_refused() -> None:
    cfg = load_config(overrides={"sim.initial_velocity": 0.05, "direction_check.settle_timeout": 1.0})
    result = run(cfg.replace(loop={"clock": "sim", "duration": 2.0}))
    assert result.exit_code == EXIT_FAULT and result.counters.ticks == 0
    assert result.reason.startswith("direction check: the pendulum is not still before the pulse within "
                                    "direction_check.settle_timeout 1 s"), result.reason


def test_motion_beyond_max_motion_stops_the_check() -> None:
    cfg = load_config(overrides={"direction_check.max_motion": 0.005, "direction_check.amplitude": 6.0})
    result = run(cfg.replace(loop={"clock": "sim", "duration": 2.0}))
    assert result.exit_code == EXIT_FAULT and result.counters.ticks == 0
    assert "more than direction_check.max_motion 0.005 rad" in result.reason, result.reason


# -- rig probe --direction --
@pytest.mark.parametrize("hardware", PROFILES)
def test_probe_direction_exit_codes(capsys, hardware: str) -> None:
    base = ["probe", "--direction", "--hardware", hardware, "--set", "loop.clock=sim"]
    assert main(base) == 0
    out = capsys.readouterr().out
    assert "this MOVES the pendulum" in out and "direction ok: encoder.direction 1" in out, out
    assert main(base + ["--set", "sim.encoder_mounting=reversed"]) == 1
    out = capsys.readouterr().out
    assert REVERSED in out and "direction not ok" in out, out
    assert main(base + ["--set", "sim.encoder_mounting=reversed", "--set", "encoder.direction=-1"]) == 0
    capsys.readouterr()
    # the check runs on --direction even where control.yaml turns it off for runs
    assert main(base + ["--set", "direction_check.enabled=false", "--set", "sim.encoder_mounting=detached"]) == 1
    assert "the encoder is not on this shaft" in capsys.readouterr().out


# -- the settings --
@pytest.mark.parametrize(("setting", "line"), [
    ("encoder.direction=2", r"rig\.yaml: encoder\.direction"),
    ("encoder.direction=true", r"rig\.yaml: encoder\.direction"),
    ("direction_check.amplitude=20", r"20 V exceeds safety\.voltage_limit 10 V \(control\.yaml: direction_check\.amplitude\)"),
    ("direction_check.max_motion=0.6", r"0\.6 rad must be below safety\.angle_limit 0\.5 rad \(control\.yaml: "
                                       r"direction_check\.max_motion\)"),
    ("sim.encoder_mounting=upside_down", r"sim\.yaml: encoder_mounting"),
])
def test_bad_settings_are_one_line(capsys, setting: str, line: str) -> None:
    code = main(["run", "--clock", "sim", "--no-log", "--set", setting])
    err = capsys.readouterr().err
    assert code != 0 and re.search(line, err), err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_a_config_without_the_section_has_the_check_off(tmp_path) -> None:
    """Sessions recorded before the check embed a control.yaml without ``direction_check``: it
    loads with the check off, so they rerun as they ran (tests/test_old_sessions_rerun.py)."""
    d = config_dir_copy(tmp_path)
    text = (d / "control.yaml").read_text()
    (d / "control.yaml").write_text(text[:text.index("direction_check:")])
    cfg = load_config(d)
    assert not cfg.control.direction_check.enabled
    assert "control.yaml: direction_check" in cfg.defaults
    result = run(cfg.replace(loop={"clock": "sim", "duration": 1.0}))
    assert result.exit_code == EXIT_OK and result.direction_check is None


def test_a_session_with_the_check_reruns_identically(tmp_path, capsys) -> None:
    path = tmp_path / "checked.mcap"
    assert main(["run", "--clock", "sim", "--duration", "2", "--quiet", "--out", str(path)]) == 0
    capsys.readouterr()
    assert main(["replay", str(path), "--rerun"]) == 0
    out = capsys.readouterr()
    assert f"rerun of {path}: identical — 2000 ticks" in out.out + out.err
    from mcap.reader import make_reader
    with path.open("rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    found = [m["direction_check"] for m in meta.values() if "direction_check" in m]
    assert len(found) == 1 and '"outcome":"expected"' in found[0]


def test_a_stop_request_during_the_check_stops_it_with_the_drive_shut_down() -> None:
    from rig.control.loop import EXIT_INTERRUPTED, ControlLoop
    from rig.runner import rig_bus
    cfg = _lockstep("rig_nodes")
    with rig_bus(cfg, None) as bus:
        loop = ControlLoop(cfg, bus)
        write, sent = loop.system.write, []

        def counting(volts: float) -> None:     # a signal lands at the check's 100th command
            sent.append(volts)
            if len(sent) == 100:
                loop.request_stop("interrupted (test)")
            write(volts)
        loop.system.write = counting
        result = loop.run()
    assert result.exit_code == EXIT_INTERRUPTED and result.reason == "interrupted (test)", result.reason
    assert result.counters.ticks == 0 and result.shutdown_ok and 100 <= len(sent) <= 102
    assert result.direction_check["outcome"] == "stopped"


def test_a_fault_the_drive_reports_during_the_check_stops_it() -> None:
    cfg = load_config(overrides={"sim.faults.amp_fault_at_s": 0.3}).replace(loop={"clock": "sim", "duration": 2.0})
    result = run(cfg)
    assert result.exit_code == EXIT_FAULT and result.counters.ticks == 0
    assert result.reason.startswith("amplifier EMCY 0x2310"), result.reason
    assert result.direction_check["outcome"] == "stopped" and result.shutdown_ok
