"""Opening a python-can bus from the ``--iface`` forms the rig accepts.

``vcan0``/``can0``/any bare name → SocketCAN; ``virtual`` or ``virtual:CHANNEL`` → python-can's
in-process virtual bus; ``INTERFACE:CHANNEL`` → any python-can interface. With no iface the
python-can configuration (``~/.canrc``, ``CAN_INTERFACE``...) decides, as ``can.Bus()`` does.
"""
from __future__ import annotations

import errno
import os
from dataclasses import dataclass
from typing import Any

import can

VIRTUAL_DEFAULT_CHANNEL = "rig"
# SocketCAN error-frame classes (linux/can/error.h), in the id of an error frame
CAN_ERR_TX_TIMEOUT, CAN_ERR_CRTL, CAN_ERR_BUSOFF, CAN_ERR_RESTARTED = 0x001, 0x004, 0x040, 0x100


class BusOpenError(RuntimeError):
    """The bus could not be opened; the message is one line for the user."""


@dataclass(frozen=True)
class IfaceSpec:
    interface: str | None
    channel: str | None

    def __str__(self) -> str:
        if self.interface is None:
            return "python-can default config"
        return f"{self.interface}:{self.channel}" if self.channel else self.interface


def parse_iface(text: str | None) -> IfaceSpec:
    if text is None or text == "":
        return IfaceSpec(None, None)
    if ":" in text:
        interface, channel = text.split(":", 1)
        if interface == "udp_multicast":
            raise BusOpenError("--iface: udp_multicast is not supported by rig (it leaves the machine)")
        return IfaceSpec(interface, channel or None)
    if text == "virtual":
        return IfaceSpec("virtual", VIRTUAL_DEFAULT_CHANNEL)
    return IfaceSpec("socketcan", text)


def open_bus(iface: IfaceSpec | str | None, can_filters: list[dict[str, Any]] | None = None,
             bitrate: int | None = None, **kwargs: Any) -> can.BusABC:
    """``can.Bus`` with the rig's defaults: kernel filters, own messages not echoed."""
    spec = iface if isinstance(iface, IfaceSpec) else parse_iface(iface)
    options: dict[str, Any] = dict(kwargs)
    if can_filters is not None:
        options["can_filters"] = can_filters
    if spec.interface == "virtual":
        options.setdefault("receive_own_messages", False)
    if spec.interface == "socketcan":
        options.setdefault("receive_own_messages", False)
    if bitrate is not None and spec.interface not in ("socketcan", "virtual", None):
        options.setdefault("bitrate", bitrate)
    try:
        if spec.interface is None:
            return can.Bus(**options)
        return can.Bus(interface=spec.interface, channel=spec.channel, **options)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        raise BusOpenError(f"cannot open CAN bus {spec}: {exc}") from None


def bus_error_text(exc: BaseException) -> str:
    """One line for a bus error, with its errno name when it has one (ENOBUFS, ENETDOWN...)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    code = getattr(exc, "error_code", None)
    if code is None:
        code = getattr(exc, "errno", None)
    if isinstance(code, int) and code in errno.errorcode:
        name = errno.errorcode[code]
        text = text.replace(f" [Error Code {code}]", "")      # python-can's own suffix
        if name not in text:
            strerror = os.strerror(code)
            text += f" [{name}]" if strerror in text else f" [{name}: {strerror}]"
    return text


def id_filters(ids: list[int]) -> list[dict[str, Any]]:
    """Exact-match kernel filters for 11-bit ids (python-can ``can_filters`` form)."""
    return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in sorted(set(ids))]
