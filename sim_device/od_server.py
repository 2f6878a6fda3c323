"""A simulated node's object dictionary (from its EDS) and its SDO server (expedited transfers).

Own code rather than canopen's LocalNode, whose pitfalls the rig's devices must not have: it
stays INITIALISING after an NMT reset (no boot-up, defaults not restored), answers SDO while
stopped, and runs write callbacks before the value is stored. Here a reset restores the EDS
defaults, the owner decides when SDO is served, and a write is checked first (``check``:
an abort code refuses it), stored, and only then reported (``written``). Live objects
(statusword, position) are read through ``live``. Values above 4 bytes are not served
(segmented transfer is refused with an abort): every object the rig uses fits in 4.
"""
from __future__ import annotations

import struct
from pathlib import Path
from typing import Callable

import canopen
from canopen import objectdictionary as odt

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


class Entry:
    """One sub-object: its value, type and access."""

    __slots__ = ("index", "sub", "struct", "size", "access", "mappable", "value", "default")

    def __init__(self, var: odt.ODVariable) -> None:
        self.index, self.sub = var.index, var.subindex
        code = _CODES.get(var.data_type)
        self.struct = struct.Struct("<" + code) if code else None
        self.size = self.struct.size if self.struct else 0
        self.access = var.access_type
        self.mappable = bool(var.pdo_mappable)
        self.default = int(var.default) if isinstance(var.default, (int, bool)) else 0
        self.value = self.default

    @property
    def bits(self) -> int:
        return self.size * 8


class ObjectDictionary:
    """The values of one node, keyed (index, sub-index); the EDS gives types, access and defaults."""

    def __init__(self, eds: Path | str, node_id: int) -> None:
        od = canopen.import_od(str(eds), node_id)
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


class SdoServer:
    """CiA 301 SDO server of one node: expedited upload/download, aborts for the rest."""

    def __init__(self, od: ObjectDictionary, node_id: int, send: Callable[[int, bytes], None],
                 check: Callable[[int, int, int], int | None] = lambda i, s, v: None,
                 written: Callable[[int, int, int], None] = lambda i, s, v: None,
                 live: Callable[[int, int], int | None] = lambda i, s: None) -> None:
        self.od, self.node_id, self._send = od, node_id, send
        self.rx_cob, self.tx_cob = 0x600 + node_id, 0x580 + node_id
        self.check, self.written, self.live = check, written, live
        self.requests = 0

    def _abort(self, index: int, sub: int, code: int) -> None:
        self._send(self.tx_cob, struct.pack("<BHBI", 0x80, index, sub, code))

    def handle(self, data: bytes) -> None:
        if len(data) != 8:
            return                      # not an SDO request: CiA 301 requests are always 8 bytes
        self.requests += 1
        cmd = data[0]
        ccs = cmd >> 5
        index, sub = struct.unpack_from("<HB", data, 1)
        if ccs == 4:                    # abort from the client
            return
        if ccs not in (1, 2):
            self._abort(index, sub, ABORT_COMMAND)
            return
        entry = self.od.entries.get((index, sub))
        if entry is None:
            self._abort(index, sub, ABORT_NO_SUB if index in self.od.indices else ABORT_NO_OBJECT)
            return
        if entry.struct is None:
            self._abort(index, sub, ABORT_UNSUPPORTED)
            return
        if ccs == 2:                    # initiate upload
            if entry.access == "wo":
                self._abort(index, sub, ABORT_WRITE_ONLY)
                return
            value = self.live(index, sub)
            if value is None:
                value = entry.value
            payload = entry.struct.pack(value) + bytes(4 - entry.size)
            self._send(self.tx_cob, struct.pack("<BHB", 0x43 | ((4 - entry.size) << 2), index, sub) + payload)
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
