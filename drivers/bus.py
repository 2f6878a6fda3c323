"""Opening a python-can bus from the ``--iface`` forms the rig accepts.

``vcan0``/``can0``/any bare name → SocketCAN; ``virtual`` or ``virtual:CHANNEL`` → python-can's
in-process virtual bus; ``INTERFACE:CHANNEL`` → any python-can interface; ``canrc`` (or no
iface) → python-can's own configuration (``~/.canrc``, ``~/can.conf``, ``$CAN_INTERFACE``...),
as ``can.Bus()`` reads it. python-can's ``udp_multicast`` is refused: it leaves the machine.
"""
from __future__ import annotations

import errno
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

VIRTUAL_DEFAULT_CHANNEL = "rig"
CANRC = "canrc"                       # --iface keyword: python-can's configuration decides
FORBIDDEN_INTERFACES = ("udp_multicast",)
SYSFS_NET = Path("/sys/class/net")    # the kernel's network interfaces (flags: IFF_UP = 0x1)
IFF_UP = 0x1
VCAN_SETUP = "sudo modprobe vcan; sudo ip link add dev vcan0 type vcan; sudo ip link set up vcan0"
EMBEDDED_HINT = "or `rig run` without --iface (the embedded simulated device, no CAN needed)"


class BusOpenError(RuntimeError):
    """The bus could not be opened; the message is one line for the user.

    ``alternative``: the problem is that this machine has no usable CAN (no SocketCAN, no such
    interface, no permission), so the line ends with what to do without one. That depends on
    the command: ``hint`` is `rig run`'s (EMBEDDED_HINT) unless the command sets its own."""

    def __init__(self, message: str, alternative: bool = False) -> None:
        super().__init__(message)
        self.alternative = alternative
        self.hint = EMBEDDED_HINT

    def __str__(self) -> str:
        return f"{self.args[0]}, {self.hint}" if self.alternative and self.hint else str(self.args[0])


@dataclass(frozen=True)
class IfaceSpec:
    interface: str | None
    channel: str | None

    def __str__(self) -> str:
        if self.interface is None:
            return "python-can default config"
        return f"{self.interface}:{self.channel}" if self.channel else self.interface


def _refuse(interface: str | None, where: str) -> None:
    if interface in FORBIDDEN_INTERFACES:
        raise BusOpenError(f"{where}: python-can's {interface} interface is not supported by rig "
                           f"(it sends over the network; use vcan/can0 or virtual)")


def parse_iface(text: str | None) -> IfaceSpec:
    if text is None or text == "" or text == CANRC:
        return IfaceSpec(None, None)
    if ":" in text:
        interface, channel = text.split(":", 1)
        _refuse(interface, "--iface")
        return IfaceSpec(interface, channel or None)
    _refuse(text, "--iface")
    if text == "virtual":
        return IfaceSpec("virtual", VIRTUAL_DEFAULT_CHANNEL)
    return IfaceSpec("socketcan", text)


def python_can_config() -> dict[str, Any] | None:
    """python-can's configuration (``~/.canrc``, env...) if it names an interface, else None."""
    try:
        config = can.util.load_config()
    except can.CanInterfaceNotImplementedError:
        return None
    except (ValueError, OSError) as exc:
        raise BusOpenError(f"python-can configuration: {exc}") from None
    return config if config.get("interface") else None


def resolve_iface(text: str | None, fallback: str | None = None) -> IfaceSpec:
    """The bus to open: ``text``, or python-can's configuration, or ``fallback`` when it has none.

    The python-can configuration is resolved here (not inside ``can.Bus``) so the interface it
    names is checked and shown to the user like any other.
    """
    spec = parse_iface(text)
    if spec.interface is not None:
        return spec
    config = python_can_config()
    if config is None:
        if fallback is not None:
            return parse_iface(fallback)
        raise BusOpenError("no CAN interface: python-can's configuration (~/.canrc, ~/can.conf, "
                           "$CAN_INTERFACE) names none; give --iface")
    _refuse(config["interface"], "python-can configuration")
    channel = config.get("channel")
    return IfaceSpec(str(config["interface"]), None if channel is None else str(channel))


def open_bus(iface: IfaceSpec | str | None, can_filters: list[dict[str, Any]] | None = None,
             bitrate: int | None = None, **kwargs: Any) -> can.BusABC:
    """``can.Bus`` with the rig's defaults: kernel filters, own messages not echoed."""
    spec = iface if isinstance(iface, IfaceSpec) else resolve_iface(iface)
    if spec.interface is None:
        spec = resolve_iface(None)
    _refuse(spec.interface, "--iface")
    options: dict[str, Any] = dict(kwargs)
    if can_filters is not None:
        options["can_filters"] = can_filters     # SocketCAN: kernel filters (CAN_RAW_FILTER)
    if spec.interface in ("socketcan", "virtual"):
        options.setdefault("receive_own_messages", False)
    if spec.interface == "socketcan":
        options.setdefault("ignore_rx_error_frames", False)   # error frames on (CAN_RAW_ERR_FILTER)
    if bitrate is not None and spec.interface not in ("socketcan", "virtual"):
        options.setdefault("bitrate", bitrate)   # SocketCAN: the bitrate is the link's (ip link)
    try:
        bus = can.Bus(interface=spec.interface, channel=spec.channel, **options)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        hint = socketcan_open_hint(spec, exc) if spec.interface == "socketcan" else None
        # no SocketCAN, no such interface, no permission: say what to do without CAN (a link down is
        # fixed by bringing it up)
        raise BusOpenError(hint or f"cannot open CAN bus {spec}: {exc}",
                           alternative=hint is not None and _errno(exc) != errno.ENETDOWN) from None
    if spec.interface == "socketcan" and spec.channel and link_is_up(spec.channel) is False:
        bus.shutdown()
        raise BusOpenError(link_down_text(spec.channel))
    return bus


def _errno(exc: BaseException) -> int | None:
    code = getattr(exc, "errno", None)
    if code is None:
        code = getattr(exc, "error_code", None)
    if code is None and exc.__cause__ is not None:
        return _errno(exc.__cause__)
    return code if isinstance(code, int) else None


def link_down_text(channel: str) -> str:
    fix = (f"sudo ip link set up {channel}" if channel.startswith("vcan") else
           f"sudo ip link set {channel} type can bitrate 1000000 restart-ms 100; sudo ip link set up {channel}")
    return f"CAN interface {channel} is down: bring it up with `{fix}`"


def socketcan_open_hint(spec: IfaceSpec, exc: BaseException) -> str | None:
    """The one line, with the fix, for the ways opening a SocketCAN interface fails (None: no hint)."""
    ch = spec.channel or "can0"
    code = _errno(exc)
    if code == errno.EAFNOSUPPORT:
        return (f"cannot open {ch}: this kernel has no SocketCAN (errno 97, address family AF_CAN not "
                f"supported); on a Linux with CAN: `{VCAN_SETUP}`")
    if code in (errno.ENODEV, errno.ENXIO):
        fix = VCAN_SETUP.replace("vcan0", ch) if ch.startswith("vcan") else \
            f"check the adapter is plugged in and its driver loaded (`ip -br link` lists the interfaces)"
        return f"no CAN interface {ch} in this kernel (ENODEV): `{fix}`"
    if code == errno.ENETDOWN:
        return link_down_text(ch)
    if code in (errno.EPERM, errno.EACCES):
        return (f"permission denied opening CAN interface {ch} ({errno.errorcode[code]}): raw CAN sockets are "
                f"blocked for this process (a container needs the host's network, e.g. `docker run --network host`, "
                f"and no seccomp/SELinux rule against AF_CAN)")
    return None


def link_is_up(channel: str, sysfs: Path | None = None) -> bool | None:
    """Whether the kernel interface is administratively up (None: not known, e.g. no sysfs)."""
    try:
        flags = int(((sysfs or SYSFS_NET) / channel / "flags").read_text().strip(), 16)
    except (OSError, ValueError):
        return None
    return bool(flags & IFF_UP)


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
