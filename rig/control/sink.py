"""Where a run's frames, ticks and events go besides the in-memory records.

The loop calls these from the 1 kHz path, so an implementation must only enqueue and
return (the MCAP session writer does its encoding and I/O in its own process).
"""
from __future__ import annotations

import time
from typing import Any, Protocol

import can

_now = time.time


class SessionSink(Protocol):
    def frame(self, msg: can.Message, tx: bool) -> None: ...
    def tick(self, k: int) -> None: ...
    def event(self, t: float, kind: str, **data: Any) -> None: ...
    def close(self) -> None: ...


class NullSink:
    """Keeps nothing: used when logging is off."""

    def frame(self, msg: can.Message, tx: bool) -> None:
        pass

    def tick(self, k: int) -> None:
        pass

    def event(self, t: float, kind: str, **data: Any) -> None:
        pass

    def close(self) -> None:
        pass


def tapped(bus: can.BusABC, sink: SessionSink) -> Any:
    """The bus as the loop uses it with ``sink``: the sink's own tap when it has one (``tap(bus)``,
    e.g. the session writer's, which stores each frame inside send/recv: one Python call per
    frame instead of three), else :class:`TappedBus`. Either shows every frame to the sink."""
    own = getattr(sink, "tap", None)
    return own(bus) if own is not None else TappedBus(bus, sink)


class TappedBus:
    """Forwards send/recv to a python-can bus and shows every frame to a sink."""

    def __init__(self, bus: can.BusABC, sink: SessionSink) -> None:
        self.bus = bus
        self.sink = sink
        self.channel_info = getattr(bus, "channel_info", "")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        # the send instant is the sent frame's bus timestamp in the log: an answer that a device
        # gives inside send() (the in-process wire) is then never stamped before its request
        msg.timestamp = _now()
        self.bus.send(msg, timeout)
        self.sink.frame(msg, True)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.bus.recv(timeout)
        if msg is not None:
            self.sink.frame(msg, False)
        return msg

    def send_periodic(self, msgs, period: float, *args, **kwargs):
        # frames the bus sends itself (kernel SYNC) come back through recv and are logged there
        return self.bus.send_periodic(msgs, period, *args, **kwargs)

    def shutdown(self) -> None:
        self.bus.shutdown()
