"""Bring-up over SDO with the ``canopen`` package, without a canopen Notifier on the loop's bus.

canopen (2.4.1) is used for what it is good at — object dictionaries from EDS/DCF, the SDO
client, PDO maps read back — and kept off the 1 kHz path. Its pitfalls, each handled here:

* no ``Network.connect()``: that starts a Notifier thread that steals frames from the loop's
  ``recv`` (and busy-spins on the closed in-process wire); frames reach canopen through
  ``Network.notify()`` from the rig's own dispatch (:meth:`SdoLink.pump`), and only during
  bring-up. No ``Network.disconnect()`` either: it would shut the loop's bus down.
* the SDO client waits on a queue that only a Notifier fills, never retries
  (``MAX_RETRIES = 1``) and times out after 0.3 s: :class:`rig.drivers.sdo_link.SdoLink` replaces
  its ``read_response`` by one that pumps the bus itself, with the config's timeout and retries.
* PDO maps are written by plain SDO downloads (disable, trans type, sub 0 = 0, entries,
  sub 0 = n, enable) — ``PdoMap.save()`` silently writes only sub 0 for a mapping object the
  EDS declares as ARRAY, and skips entries a fixed-mapping device refuses — and every map is
  read back with ``node.tpdo``/``node.rpdo`` (``node.pdo[0x1A00]`` would be RPDO1: rx and tx
  are swapped in the combined map). The rig uses what the device holds.
"""
from __future__ import annotations

from dataclasses import dataclass

import canopen
from canopen import objectdictionary as odt
from canopen.sdo.exceptions import SdoAbortedError

from rig.drivers.eds import load_od
from rig.drivers.sdo_link import SdoLink  # noqa: F401 - the profile's bring-up imports it from here

PDO_INVALID = 0x80000000
_SIGNED = {odt.INTEGER8: "b", odt.INTEGER16: "h", odt.INTEGER32: "i"}
_UNSIGNED = {8: "B", 16: "H", 32: "I"}


def eds_pdo_cob_ids(cfg) -> dict[str, list[int]]:
    """Every PDO COB-ID the two EDS files of a cia402 config declare, valid or not (kernel filters)."""
    out: dict[str, list[int]] = {"rpdo": [], "tpdo": []}
    for node, eds in ((cfg.drive.node, cfg.drive.eds), (cfg.encoder.node, cfg.encoder.eds)):
        od = load_od(cfg.eds_path(eds), node)
        for base, kind in ((0x1400, "rpdo"), (0x1800, "tpdo")):
            for n in range(512):
                if base + n in od:
                    out[kind].append(od[base + n][1].default & 0x7FF)
    return out


def od_var(node: canopen.RemoteNode, index: int, sub: int) -> odt.ODVariable:
    obj = node.object_dictionary[index]
    return obj if isinstance(obj, odt.ODVariable) else obj[sub]


def write(node: canopen.RemoteNode, index: int, sub: int, value: int) -> None:
    """One SDO download, encoded by the object's type in the EDS (KeyError if the EDS lacks it)."""
    node.sdo.download(index, sub, od_var(node, index, sub).encode_raw(value))


def read(node: canopen.RemoteNode, index: int, sub: int = 0) -> int:
    return od_var(node, index, sub).decode_raw(node.sdo.upload(index, sub))


@dataclass(frozen=True)
class MappedPdo:
    """A PDO as read back from the device: COB-ID, validity, transmission type, its entries."""

    number: int
    cob_id: int
    valid: bool
    trans: int
    entries: tuple[tuple[int, int, int, int, str], ...]   # (index, sub, bit offset, bits, struct code)

    @property
    def size(self) -> int:
        return sum(e[3] for e in self.entries) // 8

    def find(self, index: int, sub: int = 0) -> tuple[int, str] | None:
        """(byte offset, struct code) of an object in this PDO, or None."""
        for i, s, off, bits, code in self.entries:
            if (i, s) == (index, sub) and off % 8 == 0:
                return off // 8, code
        return None

    def describe(self) -> dict:
        return {"pdo": self.number, "cob_id": self.cob_id, "valid": self.valid, "trans": self.trans,
                "entries": [f"0x{i:04X}:{s:02X}/{b}" for i, s, _o, b, _c in self.entries]}


def default_pdo(maps, index: int) -> int:
    """The PDO number whose EDS default mapping carries ``index``: a valid one first, then any,
    else the first PDO of its kind."""
    maps.read(from_od=True)
    items = sorted(maps.map.items())
    if not items:
        raise KeyError("the EDS declares no PDO of this kind")
    carrying = [(not m.enabled, number) for number, m in items if any(v.index == index for v in m.map)]
    return min(carrying)[1] if carrying else items[0][0]


def configure_pdo(node: canopen.RemoteNode, maps, number: int, entries: list[int], trans: int,
                  comm_base: int, map_base: int) -> list[str]:
    """Disable, set the transmission type, remap, re-enable PDO ``number`` (1-based). Returns the
    writes the device refused (a fixed mapping refuses them: the read-back tells what it holds)."""
    refused: list[str] = []
    comm, mapping = comm_base + number - 1, map_base + number - 1
    cob = od_var(node, comm, 1).default & 0x7FF   # the EDS's COB-ID for this PDO

    def try_write(index: int, sub: int, value: int) -> bool:
        try:
            write(node, index, sub, value)
            return True
        except SdoAbortedError as exc:
            refused.append(f"0x{index:04X}:{sub:02X}={value:#x} ({exc})")
            return False

    try_write(comm, 1, cob | PDO_INVALID)
    try_write(comm, 2, trans)
    if try_write(mapping, 0, 0):
        for sub, entry in enumerate(entries, 1):
            try_write(mapping, sub, entry)
        try_write(mapping, 0, len(entries))
    try_write(comm, 1, cob)
    # every other PDO of this kind off, so nothing but ours flows
    for other in maps.map:
        if other != number and node.object_dictionary.get(comm_base + other - 1) is not None:
            try:
                if not read(node, comm_base + other - 1, 1) & PDO_INVALID:
                    try_write(comm_base + other - 1, 1, read(node, comm_base + other - 1, 1) | PDO_INVALID)
            except SdoAbortedError:
                pass
    return refused


def read_back(node: canopen.RemoteNode, maps, number: int) -> MappedPdo:
    """PDO ``number`` as the device holds it (``node.tpdo``/``node.rpdo`` read over SDO)."""
    m = maps[number]
    m.read(from_od=False)
    entries = []
    for v in m.map:
        dtype = v.od.data_type
        code = _SIGNED.get(dtype) or _UNSIGNED.get(v.length, "")
        entries.append((v.index, v.subindex, v.offset, v.length, code))
    return MappedPdo(number, m.cob_id & 0x7FF, bool(m.enabled), int(m.trans_type), tuple(entries))
