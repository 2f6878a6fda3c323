"""SocketCAN error frames (linux/can/error.h) decoded into readable events.

A Linux CAN driver reports controller trouble as *error frames*: the CAN id carries
CAN_ERR_FLAG plus a bit per error class, the 8 data bytes the details. python-can hands
them over as ``Message(is_error_frame=True)`` with the class bits in ``arbitration_id``
(the rig leaves python-can's error-frame reception on). This module turns one into
a short list of kinds (for counting), a one-line text (for the log and the summary) and
a severity: ``fatal`` for bus-off (nothing gets through any more), ``warning`` for what
degrades the bus (error-passive, overflows, transceiver faults, missing ACK), ``info``
for the rest. Pure functions, no bus, no state.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

# error classes: CAN id bits of an error frame
ERR_TX_TIMEOUT = 0x001
ERR_LOSTARB = 0x002     # data[0]: bit position, 0 = unspecified
ERR_CRTL = 0x004        # data[1]: controller status
ERR_PROT = 0x008        # data[2]: violation type, data[3]: location
ERR_TRX = 0x010         # data[4]: transceiver status
ERR_ACK = 0x020
ERR_BUSOFF = 0x040
ERR_BUSERROR = 0x080
ERR_RESTARTED = 0x100
ERR_CNT = 0x200         # data[6]: TX error counter, data[7]: RX error counter
ERR_CLASS_MASK = 0x1FFFFFFF

# data[1], controller status (CAN_ERR_CRTL_*)
CRTL_RX_OVERFLOW, CRTL_TX_OVERFLOW = 0x01, 0x02
CRTL_RX_WARNING, CRTL_TX_WARNING = 0x04, 0x08
CRTL_RX_PASSIVE, CRTL_TX_PASSIVE = 0x10, 0x20
CRTL_ACTIVE = 0x40

_CRTL = (  # bit, kind, text
    (CRTL_RX_OVERFLOW, "rx-overflow", "RX buffer overflow"),
    (CRTL_TX_OVERFLOW, "tx-overflow", "TX buffer overflow"),
    (CRTL_RX_WARNING, "error-warning", "RX errors reached warning level"),
    (CRTL_TX_WARNING, "error-warning", "TX errors reached warning level"),
    (CRTL_RX_PASSIVE, "error-passive", "RX error-passive"),
    (CRTL_TX_PASSIVE, "error-passive", "TX error-passive"),
    (CRTL_ACTIVE, "error-active", "back to error-active"),
)

# data[2], protocol violation type (CAN_ERR_PROT_*)
_PROT_TYPE = ((0x01, "single bit error"), (0x02, "frame format error"), (0x04, "bit stuffing error"),
              (0x08, "unable to send dominant bit"), (0x10, "unable to send recessive bit"),
              (0x20, "bus overload"), (0x40, "active error announcement"), (0x80, "on transmission"))

# data[3], protocol violation location (CAN_ERR_PROT_LOC_*)
_PROT_LOC = {0x03: "start of frame", 0x02: "ID bits 28-21", 0x06: "ID bits 20-18", 0x04: "substitute RTR",
             0x05: "identifier extension", 0x07: "ID bits 17-13", 0x0F: "ID bits 12-5", 0x0E: "ID bits 4-0",
             0x0C: "RTR", 0x0D: "reserved bit 1", 0x09: "reserved bit 0", 0x0B: "data length code",
             0x0A: "data section", 0x08: "CRC sequence", 0x18: "CRC delimiter", 0x19: "ACK slot",
             0x1B: "ACK delimiter", 0x1A: "end of frame", 0x12: "intermission"}

# data[4], transceiver status (CAN_ERR_TRX_*)
_TRX = {0x04: "CANH no wire", 0x05: "CANH short to BAT", 0x06: "CANH short to VCC", 0x07: "CANH short to GND",
        0x40: "CANL no wire", 0x50: "CANL short to BAT", 0x60: "CANL short to VCC", 0x70: "CANL short to GND",
        0x80: "CANL short to CANH"}

Severity = Literal["info", "warning", "fatal"]
_RANK = {"info": 0, "warning": 1, "fatal": 2}


@dataclass(frozen=True)
class CanErrorEvent:
    kinds: tuple[str, ...]          # e.g. ("bus-off",), ("error-passive", "counters")
    text: str                       # one line, e.g. "bus-off; controller: TX error-passive"
    severity: Severity
    tx_errors: int | None = None    # controller error counters, when the frame carries them
    rx_errors: int | None = None


def decode_error_frame(can_id: int, data: bytes | bytearray) -> CanErrorEvent:
    """Decode one error frame from its class bits (``arbitration_id``) and data bytes."""
    cls = can_id & ERR_CLASS_MASK
    d = bytes(data) + bytes(max(0, 8 - len(data)))
    kinds: list[str] = []
    parts: list[str] = []
    severity: Severity = "info"

    def add(kind: str, text: str, sev: Severity) -> None:
        nonlocal severity
        if kind not in kinds:
            kinds.append(kind)
        parts.append(text)
        if _RANK[sev] > _RANK[severity]:
            severity = sev

    if cls & ERR_BUSOFF:
        add("bus-off", "bus-off", "fatal")
    if cls & ERR_CRTL:
        found = [(kind, text) for bit, kind, text in _CRTL if d[1] & bit]
        if not found:
            add("controller", "controller problem (unspecified)", "warning")
        for kind, text in found:
            add(kind, f"controller: {text}", "info" if kind == "error-active" else "warning")
    if cls & ERR_RESTARTED:
        add("restarted", "controller restarted", "info")
    if cls & ERR_TX_TIMEOUT:
        add("tx-timeout", "TX timeout", "warning")
    if cls & ERR_ACK:
        add("no-ack", "no ACK on transmission (no other node listening?)", "warning")
    if cls & ERR_TRX:
        add("transceiver", f"transceiver: {_TRX.get(d[4], f'status 0x{d[4]:02X}')}", "warning")
    if cls & ERR_PROT:
        what = [text for bit, text in _PROT_TYPE if d[2] & bit] or ["unspecified"]
        where = _PROT_LOC.get(d[3])
        add("protocol", "protocol violation: " + ", ".join(what) + (f" at {where}" if where else ""), "info")
    if cls & ERR_LOSTARB:
        add("lost-arbitration", "lost arbitration" + (f" at bit {d[0]}" if d[0] else ""), "info")
    if cls & ERR_BUSERROR:
        add("bus-error", "bus error", "info")
    tx = rx = None
    if cls & ERR_CNT:
        tx, rx = d[6], d[7]
        add("counters", f"error counters TX {tx} RX {rx}", "info")
    unknown = cls & ~0x3FF
    if unknown or not cls:
        add("unknown", f"error class 0x{cls:08X}", "info")
    return CanErrorEvent(tuple(kinds), "; ".join(parts), severity, tx, rx)


def decode_message(msg) -> CanErrorEvent:
    """Same for a python-can ``Message`` with ``is_error_frame`` set."""
    return decode_error_frame(msg.arbitration_id, msg.data)
