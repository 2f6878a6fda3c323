"""What is on a CANopen bus, read-only: boot-ups and heartbeats heard, then SDO uploads.

The scan never sends an NMT command nor an SDO download, so it is safe on a bench that is
already running: it listens, then reads 0x1000 (device type) of each node-ID asked for with a
short timeout, and of those that answer the identity (0x1018), the name (0x1008) and the
heartbeat producer time (0x1017). Generic CANopen (CiA 301, 402, 406): the profile-specific
checks (what a profile's bring-up needs of its nodes) are in each profile's ``probe`` module.

SDO goes through :class:`rig.drivers.sdo_link.SdoLink` (canopen's client without a Notifier),
so the scan runs on the same bus object a run would use, embedded simulated device included.
"""
from __future__ import annotations

import struct
import time
from dataclasses import dataclass, field
from typing import Callable

import can
import canopen
from canopen import objectdictionary as odt
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from rig.drivers.canopen_ids import HEARTBEAT_BASE, STATE_BOOTUP, STATE_NAMES
from rig.drivers.sdo_link import SdoLink

ABORT_TEXT = {0x05040000: "SDO protocol timed out", 0x05040001: "command specifier not valid",
              0x06010000: "unsupported access", 0x06010001: "write-only", 0x06020000: "object does not exist",
              0x06040041: "cannot be mapped", 0x06090011: "sub-index does not exist", 0x08000000: "general error",
              0x08000022: "not in the present device state"}
# CiA 406 device type, additional information (bits 16-31): the encoder type
ENCODER_TYPES = {1: "single-turn absolute rotary", 2: "multi-turn absolute rotary",
                 3: "single-turn absolute rotary with electronic turn-count", 4: "incremental rotary",
                 5: "incremental rotary with electronic counting", 6: "incremental linear",
                 7: "incremental linear with electronic counting", 8: "absolute linear",
                 9: "absolute linear with cyclic coding", 10: "multi-sensor encoder interface"}
# CiA 402 device type, additional information bits 16-23: the drive type
DRIVE_TYPES = {1: "frequency converter", 2: "servo drive", 3: "stepper motor"}
DRIVE_PROFILE, ENCODER_PROFILE = 402, 406
IDENTITY = ("vendor", "product", "revision", "serial")


def device_kind(device_type: int) -> str:
    """0x1000 in words: ``CiA 402 drive (servo drive)``, ``CiA 406 encoder (multi-turn absolute
    rotary)``, or ``other (CiA 401)``; the profile number is the low 16 bits (CiA 301)."""
    profile, extra = device_type & 0xFFFF, device_type >> 16
    if profile == DRIVE_PROFILE:
        kind = DRIVE_TYPES.get(extra & 0xFF, f"type 0x{extra & 0xFF:02X}")
        return f"CiA 402 drive ({kind})"
    if profile == ENCODER_PROFILE:
        return f"CiA 406 encoder ({ENCODER_TYPES.get(extra, f'type 0x{extra:04X}')})"
    return f"other (CiA {profile})" if profile else "other (no device profile)"


def abort_text(code: int) -> str:
    return f"abort 0x{code:08X}" + (f" ({ABORT_TEXT[code]})" if code in ABORT_TEXT else "")


@dataclass
class Heard:
    """What one node sent while the scan listened: boot-up, its last NMT state, heartbeat times."""

    bootup: bool = False
    state: int | None = None
    times: list[float] = field(default_factory=list)

    @property
    def period_ms(self) -> float | None:
        """The median interval between its heartbeats, ms (None: fewer than two heard)."""
        gaps = sorted(b - a for a, b in zip(self.times, self.times[1:]))
        return gaps[len(gaps) // 2] * 1000.0 if gaps else None


@dataclass
class Reading:
    """One SDO upload: the value (an int, or text for a string), or why there is none."""

    value: int | str | None = None
    error: str | None = None        # "abort 0x06020000 (object does not exist)", "no answer"

    @property
    def ok(self) -> bool:
        return self.error is None

    def shown(self) -> str:
        if self.error is not None:
            return self.error
        return f"0x{self.value:X}" if isinstance(self.value, int) else repr(self.value)


@dataclass
class NodeRow:
    """One node the scan found (it answered 0x1000, or was heard)."""

    node: int
    device_type: Reading
    identity: dict[str, Reading] = field(default_factory=dict)
    name: Reading = field(default_factory=lambda: Reading(error="not read"))
    heartbeat_ms: Reading = field(default_factory=lambda: Reading(error="not read"))    # 0x1017 as read
    heard: Heard = field(default_factory=Heard)

    @property
    def kind(self) -> str:
        dt = self.device_type.value
        return device_kind(dt) if isinstance(dt, int) else "- (no SDO answer: heard only)"

    @property
    def nmt(self) -> str:
        s = self.heard.state
        if s is None:
            return "not heard"
        # a boot-up message means the node went to pre-operational (CiA 301 §7.3.2)
        return "pre-operational (boot-up heard)" if s == STATE_BOOTUP else STATE_NAMES.get(s, f"0x{s:02X}")

    def describe(self) -> dict:
        return {"node": self.node, "device_type": self.device_type.value, "kind": self.kind,
                "identity": {k: r.value for k, r in self.identity.items()}, "name": self.name.value,
                "nmt": self.nmt, "heartbeat_ms": self.heartbeat_ms.value,
                "heartbeat_seen_ms": None if self.heard.period_ms is None else round(self.heard.period_ms, 1)}


class Listener:
    """Boot-ups and heartbeats (COB-ID heartbeat_id(node), one byte) from every frame the scan sees."""

    def __init__(self) -> None:
        self.heard: dict[int, Heard] = {}
        self.frames: list[can.Message] = []        # every other frame (the profile's checks look at them)

    def __call__(self, msg: can.Message) -> None:
        node = msg.arbitration_id - HEARTBEAT_BASE
        if not (msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id) and 1 <= node <= 127 \
                and len(msg.data) == 1:
            h = self.heard.setdefault(node, Heard())
            state = msg.data[0] & 0x7F
            h.state = state
            h.bootup |= state == STATE_BOOTUP
            h.times.append(msg.timestamp)
            return
        self.frames.append(msg)


def listen(bus: can.BusABC, seconds: float, listener: Listener) -> None:
    """Feed ``listener`` every frame for ``seconds`` (a closed in-process wire: what is queued)."""
    deadline = time.perf_counter() + seconds
    closed = getattr(getattr(bus, "wire", None), "closed", False)
    while True:
        remaining = deadline - time.perf_counter()
        if remaining <= 0:
            return
        msg = bus.recv(min(remaining, 0.05))
        if msg is None:
            if closed:
                return              # nothing more can arrive on a closed wire
            continue
        listener(msg)


class Scanner:
    """SDO uploads to any node of one bus, frames canopen has no use for going to ``listener``."""

    def __init__(self, bus: can.BusABC, timeout: float, retries: int, listener: Listener,
                 idle: Callable[[], None] = lambda: None) -> None:
        self.link = SdoLink(bus, timeout, retries, listener, idle)
        self._nodes: dict[int, canopen.RemoteNode] = {}

    def node(self, node_id: int, eds: str | None = None) -> canopen.RemoteNode:
        """The RemoteNode for ``node_id`` (with ``eds``'s object dictionary the first time one is given)."""
        n = self._nodes.get(node_id)
        if n is None or (eds is not None and not len(n.object_dictionary)):
            if n is not None:
                self.link.network.pop(node_id, None)
            n = self._nodes[node_id] = self.link.add(node_id, eds)
        return n

    def upload(self, node_id: int, index: int, sub: int = 0, var: odt.ODVariable | None = None,
               timeout: float | None = None) -> Reading:
        """One SDO upload, decoded by ``var``'s type when given (else as a little-endian unsigned int
        of up to 8 bytes, or text when it is longer); ``timeout`` for this upload only."""
        link = self.link
        saved = link.timeout
        link.timeout = saved if timeout is None else timeout
        try:
            data = self.node(node_id).sdo.upload(index, sub)
        except SdoAbortedError as exc:
            return Reading(error=abort_text(exc.code))
        except SdoCommunicationError as exc:
            text = str(exc).splitlines()[0] if str(exc) else ""
            return Reading(error="no answer" if not text or "No SDO response" in text else text)
        finally:
            link.timeout = saved
        if var is not None:
            try:
                value = var.decode_raw(data)
            except (struct.error, ValueError, UnicodeDecodeError) as exc:
                return Reading(error=f"{len(data)} bytes do not decode as the EDS's type ({exc})")
            return Reading(value=int(value) if isinstance(value, bool) else value)
        if len(data) <= 8:
            return Reading(value=int.from_bytes(data, "little"))
        return Reading(value=data.decode("latin-1").rstrip("\x00"))


def _string_var() -> odt.ODVariable:
    var = odt.ODVariable("string", 0, 0)
    var.data_type = odt.VISIBLE_STRING
    return var


_VISIBLE_STRING = _string_var()


def scan(scanner: Scanner, nodes: range | list[int], timeout: float, listener: Listener) -> list[NodeRow]:
    """One row per node-ID in ``nodes`` that answers 0x1000 or was heard (boot-up, heartbeat)."""
    rows = []
    for n in nodes:
        dtype = scanner.upload(n, 0x1000, timeout=timeout)
        if not dtype.ok and dtype.error == "no answer" and n not in listener.heard:
            continue
        row = NodeRow(n, dtype, heard=listener.heard.get(n, Heard()))
        if dtype.ok or dtype.error != "no answer":
            sub0 = scanner.upload(n, 0x1018, 0, timeout=timeout)
            count = sub0.value if sub0.ok and isinstance(sub0.value, int) else 4
            for sub, key in enumerate(IDENTITY, 1):
                row.identity[key] = scanner.upload(n, 0x1018, sub, timeout=timeout) if sub <= count else \
                    Reading(error="not supported (0x1018:00)")
            row.name = scanner.upload(n, 0x1008, var=_VISIBLE_STRING, timeout=timeout)
            row.heartbeat_ms = scanner.upload(n, 0x1017, timeout=timeout)
        rows.append(row)
    for n, heard in listener.heard.items():          # heard, but outside the node-IDs asked
        if n not in nodes:
            rows.append(NodeRow(n, Reading(error="not asked (outside --nodes)"), heard=heard))
    return sorted(rows, key=lambda r: r.node)


@dataclass
class ObjectRow:
    """One object a profile's bring-up reads or writes, as the probe found it on a configured node."""

    role: str                  # "drive", "encoder"
    node: int
    index: int
    sub: int
    use: str                   # "read", "write", "mapped", "reported" (not used by the bring-up)
    required: bool
    name: str = ""
    in_eds: bool = False
    access: str = ""           # the EDS's access type
    reading: Reading = field(default_factory=Reading)

    @property
    def answered(self) -> bool:
        return self.reading.ok

    def describe(self) -> dict:
        return {"node": self.role, "object": f"0x{self.index:04X}:{self.sub:02X}", "name": self.name,
                "use": self.use, "required": self.required, "in_eds": self.in_eds, "access": self.access,
                "value": self.reading.value, "error": self.reading.error}


@dataclass
class ProfileReport:
    """What a profile's probe found about the nodes it is configured for: the objects its bring-up
    uses, the PDOs as found, the frames checked, and one line per blocker (each with its fix)."""

    profile: str
    objects: list[ObjectRow] = field(default_factory=list)
    pdos: list[dict] = field(default_factory=list)
    checks: list[str] = field(default_factory=list)      # what was checked and passed, one line each
    notes: list[str] = field(default_factory=list)       # defaults the bring-up will use, things not checked
    blockers: list[str] = field(default_factory=list)

    def describe(self) -> dict:
        return {"profile": self.profile, "objects": [o.describe() for o in self.objects], "pdos": self.pdos,
                "checks": self.checks, "notes": self.notes, "blockers": self.blockers}
