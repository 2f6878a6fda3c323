"""First contact with a cia402 bench: EDS files with objects missing, rig init's copy, the
simulator's physics override, an EDS the simulator cannot play, the wrap rule of CiA 406."""
from __future__ import annotations

import random
import re
from pathlib import Path

import pytest

from rig.cli import main
from rig.drivers.profiles.cia402.cia406 import FULL_RANGE, default_range
from rig.drivers.profiles.cia402.needs import needs
from rig.config.load import load_config
from tests.helpers import config_dir_copy

ROOT = Path(__file__).resolve().parents[1]
RUN = ["run", "--hardware", "cia402", "--clock", "sim", "--no-log", "--duration", "3"]


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main([*RUN, *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def _pp(out: str) -> list[str]:
    return [ln for ln in out.splitlines() if "peak-to-peak" in ln]


def _objects(text: str) -> list[int]:
    return sorted({int(m, 16) for m in re.findall(r"^\[([0-9A-F]{4})\]$", text, re.MULTILINE)})


def _without(text: str, index: int) -> str:
    """The EDS text with object ``index`` gone: its sections, its line in the object lists."""
    sections = re.split(r"(?m)^(?=\[)", text)
    keep = [s for s in sections if not re.match(rf"\[{index:04X}(sub[0-9A-Fa-f]+)?\]", s)]
    out = "".join(keep)
    out = re.sub(rf"(?m)^\d+=0x{index:04X}\n", "", out)
    return out


@pytest.fixture(scope="module")
def baseline_lines() -> list[str]:
    import contextlib
    import io
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
        assert main(RUN) == 0
    lines = _pp(buf.getvalue())
    assert len(lines) == 2
    return lines


def _cases() -> list[tuple[str, int]]:
    rnd = random.Random(24)
    cases = []
    for role in ("drive", "encoder"):
        objs = _objects((ROOT / f"configs/eds/{role}.eds").read_text())
        cases += [(role, i) for i in rnd.sample(objs, 7)]
    # and the objects CiA 406 lets an encoder omit, always
    return sorted(set(cases) | {("encoder", 0x6002), ("encoder", 0x6000), ("drive", 0x1016), ("drive", 0x6007)})


@pytest.mark.parametrize("role,index", _cases(), ids=lambda v: v if isinstance(v, str) else f"0x{v:04X}")
def test_an_object_removed_from_an_eds_given_to_rig_and_simulator(capsys, tmp_path, baseline_lines, role, index) -> None:
    d = config_dir_copy(tmp_path)
    path = d / f"eds/{role}.eds"
    path.write_text(_without(path.read_text(), index))
    code, out, err = _run(capsys, "--config", str(d))
    assert "Traceback" not in out + err
    cfg = load_config(d).with_hardware("cia402")
    required = {n.index for n in needs(cfg.hardware_config) if n.role == role and n.required}
    optional = {n.index for n in needs(cfg.hardware_config) if n.role == role and not n.required}
    if index in required:
        assert code != 0
    if code == 0:
        assert index not in required
        assert _pp(out) == baseline_lines
        if role == "encoder" and index in (0x6002, 0x6000):
            assert f"bring-up default (by the standard): encoder 0x{index:04X} absent:" in out
        return
    assert index not in optional, out + err
    # one line naming the node and the object: the run's reason, or the config error
    failing = [ln for ln in (out + err).splitlines() if f"0x{index:04X}" in ln]
    assert failing and role in failing[0], out + err
    if code == 2:
        assert len(err.strip().splitlines()) == 1
    else:
        assert out.splitlines()[0].startswith("rig run:") and f"0x{index:04X}" in out.splitlines()[0]


def test_a_required_object_missing_names_node_object_and_file(capsys, tmp_path) -> None:
    d = config_dir_copy(tmp_path)
    path = d / "eds/drive.eds"
    path.write_text(_without(path.read_text(), 0x1016))
    code, out, _ = _run(capsys, "--config", str(d))
    assert code == 1
    assert f"bring-up: drive (node 0x20) 0x1016:01 is not in {path}" in out.splitlines()[0]


def test_an_eds_canopen_cannot_parse_is_one_line(capsys, tmp_path) -> None:
    d = config_dir_copy(tmp_path)
    (d / "eds/encoder.eds").write_text("[1000]\nDataType=0x0007\nDefaultValue=zz\n[broken")
    code, out, err = _run(capsys, "--config", str(d))
    assert code == 2 and "Traceback" not in err
    assert err.strip().splitlines() == [ln for ln in err.strip().splitlines() if "eds/encoder.eds" in ln]
    assert len(err.strip().splitlines()) == 1


def test_a_real64_object_in_a_default_mapping_is_one_line_naming_it(capsys, tmp_path) -> None:
    d = config_dir_copy(tmp_path)
    path = d / "eds/drive.eds"
    text = path.read_text()
    text = text.replace("[ManufacturerObjects]\nSupportedObjects=2\n", "[ManufacturerObjects]\nSupportedObjects=3\n")
    text += ("\n[2012]\nParameterName=Bus voltage\nObjectType=0x7\nDataType=0x0011\nAccessType=ro\n"
             "DefaultValue=0\nPDOMapping=1\n")
    text = re.sub(r"(\[1A00sub0\][^\[]*DefaultValue=)2", r"\g<1>3", text)
    text = re.sub(r"(\[1A00sub3\][^\[]*DefaultValue=)0", r"\g<1>0x20120040", text)
    path.write_text(text)
    code, _, err = _run(capsys, "--config", str(d))
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err
    assert "drive (node 0x20) 0x1A00:03" in lines[0] and "0x2012:00 (Bus voltage)" in lines[0]


def test_rig_init_copies_the_eds_files_and_the_copy_runs(capsys, tmp_path) -> None:
    target = tmp_path / "lab"
    assert main(["init", str(target)]) == 0
    for name in ("eds/drive.eds", "eds/encoder.eds"):
        assert (target / name).read_bytes() == (ROOT / "configs" / name).read_bytes()
    capsys.readouterr()
    code, out, err = _run(capsys, "--config", str(target))
    assert code == 0, out + err
    assert len(_pp(out)) == 2


def test_the_cia402_simulator_honours_sim_plant(capsys) -> None:
    lines = {}
    for hardware in ("rig_nodes", "cia402"):
        code = main(["run", "--hardware", hardware, "--clock", "sim", "--no-log", "--duration", "3",
                     "--set", "sim.plant.J=0.005"])
        lines[hardware] = _pp(capsys.readouterr().out)
        assert code == 0
    code = main(RUN)
    plain = _pp(capsys.readouterr().out)
    assert len(lines["cia402"]) == 2 and lines["cia402"] == lines["rig_nodes"] and lines["cia402"] != plain


@pytest.mark.parametrize("device_type,operating,cpr,res,turns,want", [
    (0x00010196, 0x4, 4000, 8192, None, 4000),          # single-turn, scaling on: 0x6001
    (0x00010196, 0x0, 4000, 8192, None, 8192),          # single-turn, scaling off: 0x6501
    (0x00020196, 0x0, 4000, 8192, 4096, 8192 * 4096),   # multi-turn: 0x6501 × 0x6502
    (0x00020196, 0x0, 4000, 8192, None, FULL_RANGE),    # multi-turn without 0x6502
    (0x00040196, 0x4, 4000, None, None, FULL_RANGE),    # incremental
    (0x00000196, 0x0, 4000, None, None, FULL_RANGE),    # no type given
])
def test_the_wrap_rule_without_0x6002_is_cia406s(device_type, operating, cpr, res, turns, want) -> None:
    assert default_range(device_type, operating, cpr, res, turns)[0] == want


def test_the_shipped_encoder_is_the_rotary_type_it_plays() -> None:
    text = (ROOT / "configs/eds/encoder.eds").read_text()
    value = int(re.search(r"\[1000\][^\[]*DefaultValue=(\S+)", text).group(1), 16)
    rng = int(re.search(r"\[6002\][^\[]*DefaultValue=(\S+)", text).group(1), 0)
    cpr = int(re.search(r"\[6001\][^\[]*DefaultValue=(\S+)", text).group(1), 0)
    assert value & 0xFFFF == 0x196 and value >> 16 == 2     # CiA 406 multi-turn absolute rotary
    assert rng % cpr == 0 and rng // cpr > 1                 # its range spans whole turns, more than one


@pytest.mark.parametrize("operation", ["voltage", "torque"])
def test_needs_lists_exactly_what_the_bring_up_transfers(tmp_path, operation) -> None:
    """needs.py is the list both the bring-up's refusal and the probe use: every object the
    bring-up transfers over SDO (PDO parameters aside) is on it, and every required object it
    reads or writes is transferred."""
    from rig.control.hardware import rig_filters
    from rig.drivers.inproc import InProcessWire
    from rig.drivers.profiles.cia402.profile import System
    from rig.drivers.system import FrameStats, SystemTiming
    from rig.sim_device.runner import InlineDevice

    d = config_dir_copy(tmp_path, cia402={"drive": {"operation": operation}})
    cfg = load_config(d).with_hardware("cia402").replace(loop={"clock": "sim"})
    wire = InProcessWire("needs-test", closed=True)
    bus = wire.bus(can_filters=rig_filters(cfg))
    dev = InlineDevice(wire, cfg.hardware_config, cfg.plant, cfg.sim, "sim", cfg.control.loop.period,
                       profile="cia402").device
    seen: set[tuple[str, int, int]] = set()
    for node in dev.nodes:
        def record(data: bytes, node=node, handle=node.sdo.handle) -> None:
            if data[0] >> 5 in (1, 2):          # initiate download / upload: the multiplexer is in bytes 1..3
                seen.add((node.name, data[1] | data[2] << 8, data[3]))
            handle(data)
        node.sdo.handle = record

    class Quiet:
        def on_event(self, *a, **k) -> None: ...
        def on_drive_status(self, *a) -> None: ...

    timing = SystemTiming(period=cfg.control.loop.period, lockstep=True, answer_timeout=1.0, startup_timeout=1.0)
    system = System(bus, timing, Quiet(), FrameStats(), cfg.hardware_config)
    try:
        system.configure()
        system.activate()
    finally:
        bus.shutdown()
    listed = {(n.role, n.index, n.sub) for n in needs(cfg.hardware_config)}
    transferred = {s for s in seen if not 0x1400 <= s[1] < 0x1C00}
    assert transferred and transferred <= listed, transferred - listed
    must = {(n.role, n.index, n.sub) for n in needs(cfg.hardware_config) if n.required and n.use in ("read", "write")}
    assert must <= transferred, must - transferred


def test_a_cia402_session_carries_its_profile_file_and_eds_and_reruns(capsys, tmp_path) -> None:
    session = tmp_path / "c.mcap"
    assert main(["run", "--hardware", "cia402", "--clock", "sim", "--duration", "3", "--out", str(session)]) == 0
    from rig.session.reader import load_session
    names = set(load_session(session).attachments)
    assert {"configs/cia402.yaml", "configs/eds/drive.eds", "configs/eds/encoder.eds"} <= names
    capsys.readouterr()
    code = main(["replay", str(session), "--rerun"])
    out = capsys.readouterr().out.splitlines()
    # frames included: on the embedded device the bring-up's master heartbeat is not timed by how
    # long the SDO waits took (tests/test_commissioning_safety.py)
    assert code == 0 and out[0].startswith(f"rerun of {session}: identical"), out
