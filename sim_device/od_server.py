"""A simulated node's object dictionary (from its EDS) and its SDO server (CiA 301 §7.2.4).

Own code rather than canopen's LocalNode, whose pitfalls the rig's devices must not have: it
stays INITIALISING after an NMT reset (no boot-up, defaults not restored), answers SDO while
stopped, and runs write callbacks before the value is stored. Here a reset restores the EDS
defaults, the owner decides when SDO is served, and a write is checked first (``check``:
an abort code refuses it), stored, and only then reported (``written``). Live objects
(statusword, position) are read through ``live``.

Uploads are expedited up to 4 bytes and segmented above (the device name 0x1008, any string
or 64-bit object of the EDS); downloads are expedited only: every object a master writes to
these devices fits in 4 bytes, so a segmented download is refused with an abort.
"""
from __future__ import annotations

import struct
from pathlib import Path
from typing import Callable

from canopen import objectdictionary as odt

from rig.drivers.canopen_ids import sdo_rx_id, sdo_tx_id
from rig.drivers.eds import load_od

ABORT_TOGGLE = 0x05030000
ABORT_COMMAND = 0x05040001
ABORT_UNSUPPORTED = 0x06010000
ABORT_WRITE_ONLY = 0x06010001
ABORT_READ_ONLY = 0x06010002
ABORT_NO_OBJECT = 0x06020000
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_LENGTH = 0x06070010
ABORT_NO_SUB = 0x06090011
ABORT_RANGE = 0x06090030
ABORT_GENERAL = 0x08000000
ABORT_STATE = 0x08000022

_CODES = {odt.INTEGER8: "b", odt.INTEGER16: "h", odt.INTEGER32: "i", odt.UNSIGNED8: "B",
          odt.UNSIGNED16: "H", odt.UNSIGNED32: "I", odt.BOOLEAN: "B"}


def _encoded_default(var: odt.ODVariable) -> bytes:
    """The EDS default of a non-integer object as its bytes on the bus (empty if it has none)."""
    if var.default is None:
        return b""
    try:
        return bytes(var.encode_raw(var.default))
    except (TypeError, ValueError, struct.error):
        return b""


class Entry:
    """One sub-object: its value, type and access.

    The integer types the devices compute with have a ``struct`` and an int ``value``; any other
    type (strings, REAL32/64, 64-bit integers, domains) has no struct and holds the EDS default's
    encoding in ``data``: it is served by SDO upload as it stands, never mapped or written."""

    __slots__ = ("index", "sub", "name", "struct", "size", "access", "mappable", "value", "default", "data")

    def __init__(self, var: odt.ODVariable) -> None:
        self.index, self.sub, self.name = var.index, var.subindex, var.name
        code = _CODES.get(var.data_type)
        self.struct = struct.Struct("<" + code) if code else None
        self.size = self.struct.size if self.struct else 0
        self.access = var.access_type
        self.mappable = bool(var.pdo_mappable)
        self.default = int(var.default) if isinstance(var.default, (int, bool)) else 0
        self.value = self.default
        self.data = b"" if self.struct is not None else _encoded_default(var)

    @property
    def bits(self) -> int:
        return self.size * 8


class ObjectDictionary:
    """The values of one node, keyed (index, sub-index); the EDS gives types, access and defaults."""

    def __init__(self, eds: Path | str, node_id: int) -> None:
        od = load_od(eds, node_id)
        self.source = str(eds)
        self.entries: dict[tuple[int, int], Entry] = {}
        self.indices: set[int] = set()
        for obj in od.values():
            self.indices.add(obj.index)
            vars_ = [obj] if isinstance(obj, odt.ODVariable) else list(obj.values())
            for var in vars_:
                self.entries[(var.index, var.subindex)] = Entry(var)

    def reset(self) -> None:
        for e in self.entries.values():
            e.value = e.default

    def get(self, index: int, sub: int = 0) -> int:
        return self.entries[(index, sub)].value

    def set(self, index: int, sub: int, value: int) -> None:
        self.entries[(index, sub)].value = value

    def has(self, index: int, sub: int = 0) -> bool:
        return (index, sub) in self.entries


class _Upload:
    """A segmented upload in progress: what is being sent, how far, and the toggle expected next."""

    __slots__ = ("index", "sub", "payload", "pos", "toggle")

    def __init__(self, index: int, sub: int, payload: bytes) -> None:
        self.index, self.sub, self.payload, self.pos, self.toggle = index, sub, payload, 0, 0


class SdoServer:
    """CiA 301 SDO server of one node: expedited and segmented upload, expedited download, aborts
    for the rest."""

    def __init__(self, od: ObjectDictionary, node_id: int, send: Callable[[int, bytes], None],
                 check: Callable[[int, int, int], int | None] = lambda i, s, v: None,
                 written: Callable[[int, int, int], None] = lambda i, s, v: None,
                 live: Callable[[int, int], int | None] = lambda i, s: None) -> None:
        self.od, self.node_id, self._send = od, node_id, send
        self.rx_cob, self.tx_cob = sdo_rx_id(node_id), sdo_tx_id(node_id)
        self.check, self.written, self.live = check, written, live
        self.requests = 0
        self._upload: _Upload | None = None

    def _abort(self, index: int, sub: int, code: int) -> None:
        self._upload = None
        self._send(self.tx_cob, struct.pack("<BHBI", 0x80, index, sub, code))

    def handle(self, data: bytes) -> None:
        if len(data) != 8:
            return                      # not an SDO request: CiA 301 requests are always 8 bytes
        self.requests += 1
        cmd = data[0]
        ccs = cmd >> 5
        if ccs == 4:                    # abort from the client: the transfer in progress ends
            self._upload = None
            return
        if ccs == 3:                    # upload segment request
            self._segment(cmd)
            return
        index, sub = struct.unpack_from("<HB", data, 1)
        self._upload = None             # a new initiate request ends any transfer in progress
        if ccs not in (1, 2):
            self._abort(index, sub, ABORT_COMMAND)
            return
        entry = self.od.entries.get((index, sub))
        if entry is None:
            self._abort(index, sub, ABORT_NO_SUB if index in self.od.indices else ABORT_NO_OBJECT)
            return
        if ccs == 2:                    # initiate upload
            self._initiate_upload(entry)
            return
        if entry.struct is None:
            self._abort(index, sub, ABORT_UNSUPPORTED)
            return
        # initiate download
        if not cmd & 0x02:
            self._abort(index, sub, ABORT_GENERAL)    # segmented download: nothing here needs it
            return
        size = 4 - ((cmd >> 2) & 0x3) if cmd & 0x01 else 4
        if entry.access in ("ro", "const"):
            self._abort(index, sub, ABORT_READ_ONLY)
            return
        if size != entry.size:
            self._abort(index, sub, ABORT_LENGTH)
            return
        value = entry.struct.unpack_from(data, 4)[0]
        code = self.check(index, sub, value)
        if code:
            self._abort(index, sub, code)
            return
        entry.value = value
        self.written(index, sub, value)
        self._send(self.tx_cob, struct.pack("<BHBI", 0x60, index, sub, 0))

    def _initiate_upload(self, entry: Entry) -> None:
        """Initiate upload response: expedited (e = 1, s = 1, n unused bytes) for 1..4 bytes; else
        segmented (e = 0, s = 1, the size in bytes 4..7), the data following in upload segments."""
        index, sub = entry.index, entry.sub
        if entry.access == "wo":
            self._abort(index, sub, ABORT_WRITE_ONLY)
            return
        if entry.struct is not None:
            value = self.live(index, sub)
            payload = entry.struct.pack(entry.value if value is None else value)
        else:
            payload = entry.data
        if 1 <= len(payload) <= 4:
            self._send(self.tx_cob, struct.pack("<BHB", 0x43 | ((4 - len(payload)) << 2), index, sub)
                       + payload + bytes(4 - len(payload)))
            return
        self._upload = _Upload(index, sub, payload)
        self._send(self.tx_cob, struct.pack("<BHBI", 0x41, index, sub, len(payload)))

    def _segment(self, cmd: int) -> None:
        """Upload segment response: toggle t as requested (it must alternate, starting at 0), the
        next up to 7 bytes, n = bytes unused, c = 1 on the last segment."""
        up = self._upload
        if up is None:
            self._abort(0, 0, ABORT_COMMAND)         # no upload in progress
            return
        toggle = (cmd >> 4) & 1
        if toggle != up.toggle:
            self._abort(up.index, up.sub, ABORT_TOGGLE)
            return
        chunk = up.payload[up.pos:up.pos + 7]
        up.pos += len(chunk)
        last = up.pos >= len(up.payload)
        self._send(self.tx_cob, bytes((toggle << 4 | (7 - len(chunk)) << 1 | int(last),)) + chunk
                   + bytes(7 - len(chunk)))
        up.toggle ^= 1
        if last:
            self._upload = None
