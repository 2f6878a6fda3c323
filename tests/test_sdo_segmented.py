"""The simulated devices' SDO server against CiA 301 §7.2.4.3 (upload) and canopen's SdoClient.

Two independent checks of rig.sim_device.od_server: the frames it sends, byte by byte, as the
standard lays them out (initiate upload response with the size indicated, upload segments with
the toggle bit, n unused bytes and the last-segment flag, the aborts); and canopen's own SDO
client (not the rig's) reading every object through it over a python-can virtual bus.
"""
from __future__ import annotations

import re
import struct
import uuid
from pathlib import Path

import can
import canopen
import pytest

from rig.sim_device.od_server import ObjectDictionary, SdoServer

ROOT = Path(__file__).resolve().parent.parent
DRIVE_EDS = ROOT / "configs/eds/drive.eds"
NODE = 0x20


def _eds_with_name(tmp_path: Path, name: str) -> Path:
    """The shipped drive EDS with 0x1008 set to ``name``."""
    text = DRIVE_EDS.read_text()
    text, n = re.subn(r"(\[1008\][^\[]*DefaultValue=)[^\n]*", lambda m: m.group(1) + name, text)
    assert n == 1
    path = tmp_path / f"drive-{len(name)}.eds"
    path.write_text(text)
    return path


class _Frames:
    """An SdoServer with its answers collected."""

    def __init__(self, eds: Path) -> None:
        self.sent: list[tuple[int, bytes]] = []
        self.server = SdoServer(ObjectDictionary(eds, NODE), NODE, lambda cob, data: self.sent.append((cob, data)))

    def ask(self, *data: int) -> bytes:
        self.sent.clear()
        self.server.handle(bytes(data) + bytes(8 - len(data)))
        assert len(self.sent) == 1 and self.sent[0][0] == 0x580 + NODE
        assert len(self.sent[0][1]) == 8
        return self.sent[0][1]


def _abort_code(frame: bytes) -> int:
    assert frame[0] == 0x80
    return struct.unpack_from("<I", frame, 4)[0]


@pytest.mark.parametrize("length", [5, 7, 8, 13, 14, 15, 40])
def test_segmented_upload_frames_are_the_standards(tmp_path, length) -> None:
    name = "".join(chr(ord("a") + i % 26) for i in range(length))
    f = _Frames(_eds_with_name(tmp_path, name))
    first = f.ask(0x40, 0x08, 0x10, 0x00)
    # scs = 2, e = 0 (not expedited), s = 1 (size indicated): 0x41; multiplexer echoed; size in d
    assert first[0] == 0x41 and first[1:4] == bytes((0x08, 0x10, 0x00))
    assert struct.unpack_from("<I", first, 4)[0] == length
    got, toggle = b"", 0
    while True:
        seg = f.ask(0x60 | toggle << 4)          # ccs = 3, t
        assert seg[0] >> 5 == 0                  # scs = 0
        assert (seg[0] >> 4) & 1 == toggle       # t echoed
        unused = (seg[0] >> 1) & 0x7
        got += seg[1:8 - unused]
        if seg[0] & 1:                           # c: no more segments
            break
        assert unused == 0                       # only the last segment may carry fewer than 7 bytes
        toggle ^= 1
    assert got == name.encode()
    assert len(got) == length
    # the transfer is over: a further segment request is not valid
    assert _abort_code(f.ask(0x60 | (toggle ^ 1) << 4)) == 0x05040001


def test_a_wrong_toggle_bit_aborts_the_transfer(tmp_path) -> None:
    f = _Frames(_eds_with_name(tmp_path, "twenty characters...."))
    f.ask(0x40, 0x08, 0x10, 0x00)
    assert f.ask(0x60)[0] & 0x10 == 0
    frame = f.ask(0x60)                           # toggle 0 again: should have been 1
    assert _abort_code(frame) == 0x05030000 and frame[1:4] == bytes((0x08, 0x10, 0x00))
    assert _abort_code(f.ask(0x70)) == 0x05040001  # aborted: no transfer left


def test_a_client_abort_ends_the_transfer(tmp_path) -> None:
    f = _Frames(_eds_with_name(tmp_path, "a long device name"))
    f.ask(0x40, 0x08, 0x10, 0x00)
    f.server.handle(bytes((0x80, 0x08, 0x10, 0x00, 0, 0, 0, 0x08)))
    assert _abort_code(f.ask(0x60)) == 0x05040001


def test_four_bytes_or_fewer_are_expedited_with_n_unused() -> None:
    f = _Frames(DRIVE_EDS)
    frame = f.ask(0x40, 0x00, 0x10, 0x00)          # 0x1000 UNSIGNED32: e = 1, s = 1, n = 0
    assert frame[0] == 0x43 and struct.unpack_from("<I", frame, 4)[0] == 0x00020192
    frame = f.ask(0x40, 0x18, 0x10, 0x00)          # 0x1018:00 UNSIGNED8: n = 3
    assert frame[0] == 0x4F and frame[4] == 4


def test_segmented_download_is_refused_and_unknown_objects_abort() -> None:
    f = _Frames(DRIVE_EDS)
    assert _abort_code(f.ask(0x21, 0x17, 0x10, 0x00, 2, 0, 0, 0)) == 0x08000000
    assert _abort_code(f.ask(0x40, 0x34, 0x12, 0x00)) == 0x06020000
    assert _abort_code(f.ask(0x40, 0x18, 0x10, 0x09)) == 0x06090011


@pytest.fixture
def client_and_server(tmp_path):
    """canopen's RemoteNode on one end of a virtual bus, the simulated node's server on the other."""
    channel = f"sdo-{uuid.uuid4().hex[:8]}"
    name = "rig CiA 402 drive, a name longer than one segment"
    eds = _eds_with_name(tmp_path, name)
    server_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    server = SdoServer(ObjectDictionary(eds, NODE), NODE, lambda cob, data: server_bus.send(
        can.Message(arbitration_id=cob, data=data, is_extended_id=False)))

    def serve(msg: can.Message) -> None:
        if msg.arbitration_id == 0x600 + NODE:
            server.handle(bytes(msg.data))

    notifier = can.Notifier(server_bus, [serve], timeout=0.01)
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel, receive_own_messages=False)
    node = network.add_node(NODE, str(eds))
    node.sdo.RESPONSE_TIMEOUT = 2.0
    try:
        yield node, name
    finally:
        network.disconnect()
        notifier.stop()
        server_bus.shutdown()


def test_canopen_sdo_client_reads_every_object_through_the_server(client_and_server) -> None:
    node, name = client_and_server
    assert node.sdo.upload(0x1008, 0) == name.encode()
    assert node.sdo[0x1008].raw == name
    assert node.sdo[0x1000].raw == 0x00020192
    assert [node.sdo[0x1018][s].raw for s in (1, 2, 3, 4)] == [0, 0x402, 0x00010000, 1]
    od = node.object_dictionary
    for obj in od.values():
        variables = [obj] if isinstance(obj, canopen.objectdictionary.ODVariable) else list(obj.values())
        for var in variables:
            data = node.sdo.upload(var.index, var.subindex)
            assert var.decode_raw(data) == (var.default if var.index != 0x1008 else name), hex(var.index)
