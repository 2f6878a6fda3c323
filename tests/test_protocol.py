"""The CAN layout: every frame round-trips, scaling and saturation, strict loading."""
from __future__ import annotations

import math

import pytest

from rig.drivers.profiles.rig_nodes.protocol import REQUIRED_FRAMES, load_layout
from rig.config_io.strict_yaml import ConfigError
from tests.helpers import config_dir_copy

LAYOUT = load_layout()


def sample_value(ftype: str, scale: float, i: int) -> object:
    if ftype.startswith("bytes"):
        return bytes(range(i, i + int(ftype[5:])))
    if ftype == "f32":
        return 0.125 * (i + 1)
    signed = ftype.startswith("i")
    bits = int(ftype[1:])
    raw = (-(2 ** (bits - 1)) + 3 + i) if signed else (2 ** bits - 2 - i)
    return raw * scale


@pytest.mark.parametrize("name", sorted(LAYOUT.codecs))
def test_every_frame_round_trips(name: str) -> None:
    codec = LAYOUT.codecs[name]
    values = [sample_value(f.type, f.scale, i) for i, f in enumerate(codec.spec.fields)]
    data = codec.encode(*values)
    assert len(data) == codec.dlc <= 8
    decoded = codec.decode(data)
    for f, v in zip(codec.spec.fields, values):
        got = decoded[f.name]
        if isinstance(v, float):
            assert math.isclose(got, v, rel_tol=1e-9, abs_tol=1e-12), (name, f.name)
        else:
            assert got == v, (name, f.name)


def test_voltage_scaling_and_saturation() -> None:
    cmd = LAYOUT.amplifier_command
    assert cmd.encode(0x000F, 1.2346) == bytes([0x0F, 0x00]) + (1235).to_bytes(2, "little", signed=True)
    assert cmd.decode(cmd.encode(0x000F, 99.0))["voltage"] == pytest.approx(32.767)
    assert cmd.decode(cmd.encode(0x000F, -99.0))["voltage"] == pytest.approx(-32.768)


def test_encoder_layout_is_little_endian_counts() -> None:
    pos = LAYOUT.encoder_position
    assert pos.pack(-2, 7, 1) == bytes([0xFE, 0xFF, 0xFF, 0xFF, 7, 1])
    assert LAYOUT.rad_per_count == pytest.approx(math.radians(0.09))


def test_canopen_ids_follow_node_ids() -> None:
    n = LAYOUT.nodes
    assert LAYOUT.encoder_position.cob_id == 0x180 + n.encoder
    assert LAYOUT.amplifier_status.cob_id == 0x180 + n.amplifier
    assert LAYOUT.amplifier_command.cob_id == 0x200 + n.amplifier
    assert LAYOUT.amplifier_emcy.cob_id == 0x080 + n.amplifier
    assert LAYOUT.encoder_heartbeat.cob_id == 0x700 + n.encoder
    assert LAYOUT.master_heartbeat.cob_id == 0x700 + n.master
    assert set(REQUIRED_FRAMES) <= set(LAYOUT.codecs)


def test_decode_rejects_wrong_dlc_naming_the_frame() -> None:
    with pytest.raises(ValueError, match=r"encoder_position \(0x190\): DLC 5, expected 6"):
        LAYOUT.encoder_position.decode(b"\0" * 5)


@pytest.mark.parametrize("edit, field, problem", [
    ({"bitrat": 5}, "bitrat", "unknown key"),
    ({"nodes": {"encoder": "sixteen"}}, "nodes.encoder", "expected an integer"),
    ({"nodes": {"encoder": 200}}, "nodes.encoder", "must be <= 127, got 200"),
    ({"frames": {"sync": {"cob_id": 0x190}}}, "frames", "share CAN id 0x190"),
    ({"frames": {"sync": {"fields": [{"name": "counter", "type": "u9"}]}}}, "frames.sync.fields[0].type",
     "expected 'u8', 'i8'"),
])
def test_bad_layout_is_one_line_naming_file_and_field(tmp_path, edit, field, problem) -> None:
    d = config_dir_copy(tmp_path, can=edit)
    with pytest.raises(ConfigError) as exc:
        load_layout(d / "can.yaml")
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(str(d / "can.yaml"))
    assert f": {field}: " in msg and problem in msg


def test_protocol_doc_is_generated_from_the_layout() -> None:
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(root / "tools" / "gen_protocol_doc.py"), "--check"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_every_declared_field_type_packs_as_its_size() -> None:
    """FieldSpec.type is declared as a Literal; each member must map to a struct code of its width."""
    import struct
    from typing import get_args, get_type_hints

    from rig.drivers.profiles.rig_nodes.protocol import FieldSpec
    sizes = {t: struct.calcsize("<" + FieldSpec("f", t).struct_code) for t in get_args(get_type_hints(FieldSpec)["type"])}
    assert sizes == {"u8": 1, "i8": 1, "u16": 2, "i16": 2, "u32": 4, "i32": 4, "f32": 4,
                     **{f"bytes{n}": n for n in range(1, 9)}}
