"""An in-process CAN wire: python-can ``BusABC`` ends plus synchronous device ports.

python-can's ``virtual`` interface deep-copies each frame for every receiver and hands it
to another thread (≈ 26 µs per frame here), too slow for a lockstep simulation at ≥ 100×
real time or for a 1 kHz loop with a simulator thread fighting it for the GIL. On this
wire a simulated device can be attached as a *port*: it handles each frame synchronously
in the sender's thread, in bus order, and its answers are queued for the bus ends. The
frames are still real ``can.Message`` objects with 8-byte payloads through the
``BusABC.send``/``recv`` interface, with acceptance filters applied as a kernel would.

The wire is an explicit object passed to both sides (no module-level channel registry).
A *closed* wire has no sender outside the threads that call ``recv`` (every device on it is
an inline port answering inside ``send``): an empty queue is then final, so ``recv`` returns
None at once instead of waiting out its timeout. A lost frame costs no wall time.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any, Callable

import can


_new_message = can.Message.__new__


def _copy(msg: can.Message, timestamp: float, channel: str) -> can.Message:
    """A received copy of ``msg``, as a bus delivers it.

    Built slot by slot rather than through ``Message.__init__`` (which re-validates every
    field): the copy is ~4× cheaper, and it is made for every frame of every tick.
    """
    m = _new_message(can.Message)
    m.timestamp = timestamp
    m.arbitration_id = msg.arbitration_id
    m.is_extended_id = msg.is_extended_id
    m.is_remote_frame = msg.is_remote_frame
    m.is_error_frame = msg.is_error_frame
    m.channel = channel
    m.dlc = msg.dlc
    m.data = bytearray(msg.data)
    m.is_fd = msg.is_fd
    m.is_rx = True
    m.bitrate_switch = msg.bitrate_switch
    m.error_state_indicator = msg.error_state_indicator
    return m


class _Acceptance:
    """Acceptance filter as the kernel applies it, with a fast path for exact 11-bit ids."""

    def __init__(self, can_filters: list[dict[str, Any]] | None) -> None:
        self.all = not can_filters
        self.ids: set[int] | None = None
        self.filters = can_filters or []
        if can_filters and all(f.get("can_mask") == 0x7FF and not f.get("extended") for f in can_filters):
            self.ids = {f["can_id"] for f in can_filters}

    def __call__(self, msg: can.Message) -> bool:
        if self.all:
            return True
        if self.ids is not None:
            return not msg.is_extended_id and msg.arbitration_id in self.ids
        for f in self.filters:
            if "extended" in f and f["extended"] != msg.is_extended_id:
                continue
            if (f["can_id"] ^ msg.arbitration_id) & f["can_mask"] == 0:
                return True
        return False


class InProcessWire:
    """Connects bus ends and synchronous ports in one process.

    Who receives a frame depends only on its sender and its id (and the id's kind), so the
    acceptance decisions are made once per (sender, id) and kept in a route table; attaching
    an end or a port, or changing a filter, clears the tables.

    Timestamps: a received copy is stamped with the wall clock when it is delivered. The
    answers a port gives while it handles one frame (a SYNC's encoder, truth and status
    frames) are delivered within microseconds of each other and share one stamp, taken
    after the frame that caused them was sent: still causal and monotonic, one clock read
    per burst instead of one per frame.
    """

    def __init__(self, channel: str = "inproc", closed: bool = False) -> None:
        self.channel = channel
        self.closed = closed              # no sender but the callers of recv: never wait
        self._ends: list[InProcessBus] = []
        # (acceptance, handler, {standard id: direct handler}) per port
        self._ports: list[tuple[_Acceptance, Callable[[can.Message], None], dict]] = []
        self.frames = 0
        self._port_routes: dict[int, tuple[InProcessBus, ...]] = {}   # id key → ends (frames from ports)
        self._burst_ts: float | None = None   # None: no burst; 0.0: a burst without its stamp yet

    def bus(self, can_filters: list[dict[str, Any]] | None = None, **kwargs: Any) -> "InProcessBus":
        return InProcessBus(self, can_filters=can_filters, **kwargs)

    def attach(self, handler: Callable[[can.Message], None],
               can_filters: list[dict[str, Any]] | None = None) -> Callable[[can.Message], None]:
        """Attach a synchronous port; returns its ``send`` for frames the port transmits."""
        self._ports.append((_Acceptance(can_filters), handler, {}))
        self._routes_changed()
        return self._deliver_from_port

    def direct(self, handler: Callable[[can.Message], None],
               by_id: dict[int, Callable[[can.Message], None]]) -> None:
        """Let the port attached with ``handler`` take frames of these standard ids straight in.

        ``by_id[id]`` must do with a frame of that id exactly what ``handler`` does (it replaces
        the port's own dispatch, one Python call layer or more per frame); frames of other ids,
        and extended ones, still go to ``handler``. An empty mapping undoes it."""
        for i, (accept, h, _old) in enumerate(self._ports):
            if h == handler:
                self._ports[i] = (accept, h, dict(by_id))
                self._routes_changed()
                return
        raise ValueError("direct(): that handler is not attached to this wire")

    def _routes_changed(self) -> None:
        self._port_routes.clear()
        for end in self._ends:
            end._routes.clear()

    def _route(self, sender: "InProcessBus", key: int, msg: can.Message) -> tuple[tuple, tuple]:
        ends = tuple(end for end in self._ends
                     if (end is not sender or end.receive_own_messages) and end.accept(msg))
        # ports get the sender's message itself: they read it synchronously and keep nothing
        std = not msg.is_extended_id
        ports = tuple(by_id.get(msg.arbitration_id, handler) if std else handler
                      for accept, handler, by_id in self._ports if accept(msg))
        route = sender._routes[key] = (ends, ports)
        return route

    def _deliver_from_port(self, msg: can.Message) -> None:
        """A frame sent by a port: copies to the ends that accept it (ports do not hear ports)."""
        self.deliver_many((msg,))

    def deliver_many(self, msgs: tuple[can.Message, ...] | list[can.Message]) -> None:
        """What the port's ``send`` does with each of ``msgs``, in order, in one call: for the
        answers a port gives to one frame (a SYNC's encoder, truth and status), which share one
        stamp as a burst does. A port keeps nothing it sent, so each end gets its own copy."""
        routes = self._port_routes
        self.frames += len(msgs)
        ts = 0.0
        channel = self.channel
        for msg in msgs:
            key = msg.arbitration_id if not msg.is_extended_id else -1 - msg.arbitration_id
            ends = routes.get(key)
            if ends is None:
                ends = routes[key] = tuple(end for end in self._ends if end.accept(msg))
            if ends:
                if not ts:
                    ts = self._burst_ts
                    if not ts:
                        ts = time.time()
                        if self._burst_ts is not None:
                            self._burst_ts = ts
                for end in ends:
                    m = _new_message(can.Message)      # _copy(msg, ts, channel), inline
                    m.timestamp = ts
                    m.arbitration_id = msg.arbitration_id
                    m.is_extended_id = msg.is_extended_id
                    m.is_remote_frame = msg.is_remote_frame
                    m.is_error_frame = msg.is_error_frame
                    m.channel = channel
                    m.dlc = msg.dlc
                    m.data = bytearray(msg.data)
                    m.is_fd = msg.is_fd
                    m.is_rx = True
                    m.bitrate_switch = msg.bitrate_switch
                    m.error_state_indicator = msg.error_state_indicator
                    end._queue.append(m)               # end._push(m), inline
                    if end._waiting:
                        end._wake()


class InProcessBus(can.BusABC):
    """One end of an :class:`InProcessWire`; behaves like any python-can bus."""

    def __init__(self, wire: InProcessWire, channel: Any = None,
                 can_filters: list[dict[str, Any]] | None = None,
                 receive_own_messages: bool = False, **kwargs: Any) -> None:
        self.wire = wire
        self.receive_own_messages = receive_own_messages
        self.channel_info = f"in-process wire {wire.channel}"
        self._queue: deque[can.Message] = deque()     # delivered, not yet received; see receive_queue()
        self._ready = threading.Condition(threading.Lock())
        self._waiting = False
        self._open = True
        self._routes: dict[int, tuple[tuple, tuple]] = {}   # id key → (ends, ports) for frames sent here
        super().__init__(channel=wire.channel, can_filters=can_filters, **kwargs)
        wire._ends.append(self)
        wire._routes_changed()

    @property
    def recv_never_waits(self) -> bool:
        """True on a closed wire: nothing can arrive while a caller waits (every sender runs in the
        threads that call recv), so ``recv(timeout)`` returns at once when nothing is queued. A
        caller that must let time pass then sleeps instead of polling, which would spin."""
        return self.wire.closed

    def set_filters(self, filters: Any = None) -> None:
        # applied at delivery, as kernel filters are; recv() then need not filter again
        self.accept = _Acceptance(filters)
        self._filters = None
        if hasattr(self, "_routes"):
            self.wire._routes_changed()

    def _push(self, msg: can.Message) -> None:
        self._queue.append(msg)              # deque.append is atomic; wake a waiter only if any
        if self._waiting:
            self._wake()

    def _wake(self) -> None:
        with self._ready:
            self._ready.notify()

    def receive_queue(self) -> deque[can.Message]:
        """This end's receive buffer, for a consumer that polls it every tick without a call per frame.

        It holds the frames delivered (filters applied) and not yet received, oldest first; the
        wire only ever appends to its right (atomically, from any thread). The contract: the
        bus's one reader may take from its left, ``q.popleft() if q else None`` being exactly
        ``recv(0.0)`` (an empty queue: nothing can arrive without a wait), and does nothing else
        with it. A consumer that also waits calls ``recv(timeout)``, which takes from the same queue.
        """
        return self._queue

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        q = self._queue
        if q:
            return q.popleft(), True
        if timeout == 0.0 or self.wire.closed:
            return None, True
        with self._ready:
            self._waiting = True
            try:
                if not q:
                    self._ready.wait(timeout)
            finally:
                self._waiting = False
            return (q.popleft() if q else None), True

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """As BusABC.recv (filters were applied at delivery), without its per-frame logging call."""
        q = self._queue
        if q:
            return q.popleft()
        if timeout == 0.0 or self.wire.closed:       # nothing can arrive: no wait (each tick's last poll)
            return None
        return self._recv_internal(timeout)[0]

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Copies to the other ends that accept the frame, then the ports (in this thread).

        The wire's delivery is inline here: this runs for the SYNC and the command of every tick."""
        if not self._open:
            raise can.CanOperationError("in-process bus is shut down")
        wire = self.wire
        wire.frames += 1
        key = msg.arbitration_id if not msg.is_extended_id else -1 - msg.arbitration_id
        route = self._routes.get(key)
        if route is None:
            route = wire._route(self, key, msg)
        ends, ports = route
        if ends:
            ts, channel = time.time(), wire.channel
            for end in ends:
                end._push(_copy(msg, ts, channel))
        if ports:
            outer, wire._burst_ts = wire._burst_ts, 0.0
            try:
                for handler in ports:
                    handler(msg)
            finally:
                wire._burst_ts = outer

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            if self in self.wire._ends:
                self.wire._ends.remove(self)
                self.wire._routes_changed()
        super().shutdown()


def receive_queue_of(bus: can.BusABC) -> deque[can.Message] | None:
    """``bus``'s receive buffer (:meth:`InProcessBus.receive_queue`) if it is an in-process wire's
    end, else None: any other bus (SocketCAN, a wrapper such as rig's session tap) is read through
    ``recv`` only."""
    return bus.receive_queue() if isinstance(bus, InProcessBus) else None
