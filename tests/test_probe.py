"""`rig probe`: the table, the verdict and its exit code, read-only on the bus, --json's rules."""
from __future__ import annotations

import json
import uuid

import can
import pytest

from rig.cli import main
from rig.config.load import load_config
from rig.sim_device.runner import DeviceRunner
from tests.helpers import config_dir_copy


def _probe(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(["probe", "--listen", "0", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("hardware", ["cia402", "rig_nodes"])
def test_embedded_default_is_ready_for_both_profiles(capsys, hardware) -> None:
    code, out, err = _probe(capsys, "--hardware", hardware)
    assert code == 0, out + err
    assert out.splitlines()[-1] == f"ready for `rig run --hardware {hardware}`"
    assert "blocker" not in out and "Traceback" not in err
    rows = [ln.split() for ln in out.splitlines() if ln.startswith("  0x")]
    assert [r[0] for r in rows] == ["0x10", "0x20"]


def test_cia402_rows_decode_type_identity_and_name_and_list_every_bring_up_object(capsys) -> None:
    code, out, _ = _probe(capsys, "--hardware", "cia402")
    assert code == 0
    enc = next(ln for ln in out.splitlines() if ln.startswith("  0x10"))
    drv = next(ln for ln in out.splitlines() if ln.startswith("  0x20"))
    # the shipped EDS: 0x1000 = 0x00020196 / 0x00020192, products 0x406 / 0x402, names by segmented upload
    assert "CiA 406 encoder (multi-turn absolute rotary)" in enc and enc.endswith("rig CiA 406 encoder")
    assert "CiA 402 drive (servo drive)" in drv and drv.endswith("rig CiA 402 drive")
    assert " 0x406 " in enc and " 0x402 " in drv
    for obj in ("0x1016:01", "0x6007:00", "0x607E:00", "0x6002:00", "0x6004:00"):
        assert obj in out
    assert "encoder  TPDO1  COB-ID 0x190 valid trans 1    [0x6004:00/32]" in out


def test_json_is_written_and_an_existing_file_refused_unless_force(capsys, tmp_path) -> None:
    path = tmp_path / "probe.json"
    code, _, _ = _probe(capsys, "--hardware", "cia402", "--json", str(path))
    data = json.loads(path.read_text())
    assert code == 0 and data["ready"] is True and [n["node"] for n in data["nodes"]] == [0x10, 0x20]
    assert {o["object"] for o in data["objects"]} >= {"0x1016:01", "0x6007:00", "0x607E:00"}
    path.write_text("keep")
    code, out, err = _probe(capsys, "--hardware", "cia402", "--json", str(path))
    assert code == 2 and path.read_text() == "keep"
    assert err.strip().splitlines() == [f"rig: error: {path}: exists; --json never replaces a file silently (--force replaces it)"]
    code, _, _ = _probe(capsys, "--hardware", "cia402", "--json", str(path), "--force")
    assert code == 0 and json.loads(path.read_text())["hardware"] == "cia402"
    assert [p.name for p in tmp_path.iterdir()] == ["probe.json"]     # no temporary file left


@pytest.mark.parametrize("nodes", ["0-5", "9-3", "x", "1-200", "1-2-3"])
def test_bad_node_range_is_one_line_exit_2(capsys, nodes) -> None:
    code, _, err = _probe(capsys, "--nodes", nodes)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "--nodes" in err


class _Bench:
    """A simulated device in its own thread on a python-can virtual bus, and a sniffer of every frame."""

    def __init__(self, cfg) -> None:
        self.channel = f"probe-{uuid.uuid4().hex[:8]}"
        self.dev_bus = can.Bus(interface="virtual", channel=self.channel, receive_own_messages=False)
        self.sniffer = can.Bus(interface="virtual", channel=self.channel, receive_own_messages=False)
        self.runner = DeviceRunner(self.dev_bus, cfg.hardware_config, cfg.plant, cfg.sim, "real",
                                   cfg.control.loop.period, profile=cfg.hardware).start()

    def frames(self) -> list[can.Message]:
        out = []
        while (msg := self.sniffer.recv(0.0)) is not None:
            out.append(msg)
        return out

    def close(self) -> None:
        self.runner.stop()
        self.dev_bus.shutdown()
        self.sniffer.shutdown()


def _sent_by_rig(frames: list[can.Message], device_ids: set[int]) -> list[can.Message]:
    return [m for m in frames if m.arbitration_id not in device_ids]


def test_on_a_virtual_bus_the_probe_is_read_only_and_a_missing_configured_node_is_exit_1(capsys, tmp_path) -> None:
    bench = _Bench(load_config().with_hardware("cia402"))
    try:
        iface = f"virtual:{bench.channel}"
        code, out, err = _probe(capsys, "--hardware", "cia402", "--iface", iface, "--nodes", "16-32")
        assert code == 0, out + err
        assert out.splitlines()[-1] == f"ready for `rig run --hardware cia402 --iface {iface}`"
        # the drive configured at a node-ID nobody answers: one blocker line naming it, exit 1
        d = config_dir_copy(tmp_path, cia402={"drive": {"node": 0x21}})
        code, out, err = _probe(capsys, "--config", str(d), "--iface", iface, "--hardware", "cia402",
                                "--nodes", "16")
        blockers = [ln for ln in out.splitlines() if ln.startswith("blocker:")]
        assert code == 1 and out.splitlines()[-1] == "not ready: 1 blocker(s)"
        assert len(blockers) == 1 and blockers[0].startswith("blocker: drive (node 0x21): no answer to SDO 0x1000")
        rig = _sent_by_rig(bench.frames(), {0x590, 0x5A0, 0x710, 0x720, 0x90, 0xA0})
        assert rig, "the probe sent its SDO requests"
        # no NMT command, no SYNC, and every SDO request an upload (ccs 2, 3) or an abort (4)
        assert not [m for m in rig if m.arbitration_id in (0x000, 0x080)]
        assert all(0x601 <= m.arbitration_id <= 0x67F for m in rig)
        assert {m.data[0] >> 5 for m in rig} <= {2, 3, 4}
    finally:
        bench.close()


def test_rig_nodes_operational_nodes_must_answer_the_one_sync(capsys) -> None:
    cfg = load_config()
    bench = _Bench(cfg)
    try:
        iface = f"virtual:{bench.channel}"
        start = can.Bus(interface="virtual", channel=bench.channel, receive_own_messages=False)
        start.send(can.Message(arbitration_id=0x000, is_extended_id=False, data=bytes((0x01, 0))))   # NMT start
        start.shutdown()
        bench.frames()                      # the test's own NMT start is not the probe's
        code, out, err = _probe(capsys, "--iface", iface, "--nodes", "16-32")
        assert code == 0, out + err
        lay = cfg.layout
        assert f"ok: encoder (node 0x{lay.nodes.encoder:02X}): encoder_position (0x{lay.encoder_position.cob_id:03X}" in out
        assert f"ok: amplifier (node 0x{lay.nodes.amplifier:02X}): amplifier_status" in out
        sent = _sent_by_rig(bench.frames(), set(lay.ids("encoder_position", "amplifier_status", "sim_truth",
                                                         "encoder_heartbeat", "amplifier_heartbeat")))
        syncs = [m for m in sent if m.arbitration_id == lay.sync.cob_id]
        assert len(syncs) == 1 and not [m for m in sent if m.arbitration_id == 0x000]
    finally:
        bench.close()


def _eds_without(d, role: str, index: int) -> None:
    from tests.test_commissioning import _without
    path = d / f"eds/{role}.eds"
    path.write_text(_without(path.read_text(), index))


def test_an_optional_object_absent_is_a_note_a_required_one_a_blocker(capsys, tmp_path) -> None:
    d = config_dir_copy(tmp_path / "a")
    _eds_without(d, "encoder", 0x6002)
    code, out, _ = _probe(capsys, "--config", str(d), "--hardware", "cia402")
    assert code == 0
    assert "note: bring-up default: encoder 0x6002 absent: multi-turn absolute encoder without 0x6501/0x6502: " \
           "wraps at 2^32 (0x1000 = 0x00020196)" in out
    d = config_dir_copy(tmp_path / "b")
    _eds_without(d, "drive", 0x6007)
    code, out, _ = _probe(capsys, "--config", str(d), "--hardware", "cia402")
    blockers = [ln for ln in out.splitlines() if ln.startswith("blocker:")]
    assert code == 1 and len(blockers) == 1
    assert blockers[0].startswith(f"blocker: drive (node 0x20) 0x6007:00 is not in {d / 'eds/drive.eds'}")
