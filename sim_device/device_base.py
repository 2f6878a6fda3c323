"""What the simulated devices of every profile share (sim_device/device.py's rig_nodes device and
sim_device/profiles/*): the frame entry point, the encoder's quantiser and the event log, so a
profile's device holds only what its nodes do differently."""
from __future__ import annotations

import math
from typing import Any, Callable

import can


class DeviceBase:
    """A subclass sets ``_handlers`` (COB-ID → handler(msg, now)), ``unknown_frames``, ``clock``,
    ``now``, ``theta``, ``rad_per_count``, ``_round`` (the quantiser rounds instead of flooring),
    ``events`` and ``on_event``, and ``faults``: its fault injector (sim.yaml ``faults``) or None."""

    # no class-level defaults: a class attribute shadowed by an instance one keeps CPython 3.11 from
    # specialising the attribute loads of the per-frame path (measured: +7 % instructions per tick)
    faults: Any
    _handlers: dict[int, Callable[[can.Message, float], None]]
    _round: bool
    __slots__ = ()       # a subclass may keep its attributes in slots (SimDevice does)

    def handle(self, msg: can.Message, now: float) -> None:
        """One received frame: an id no node consumes is counted unknown, error and remote frames
        are ignored, the injector may drop it (and, on the real clock, releases what is due)."""
        handler = self._handlers.get(msg.arbitration_id)
        if handler is None or msg.is_extended_id:
            self.unknown_frames += 1
            return
        if msg.is_error_frame or msg.is_remote_frame:
            return
        faults = self.faults
        if faults is not None:
            if faults.drop_rx(msg):
                return
            if self.clock == "real":
                self.now = faults.now = now
                faults.release(now)
        handler(msg, now)

    def counts(self) -> int:
        """The encoder's count of the plant's angle (floor, or round: sim.yaml ``quantiser``)."""
        q = self.theta / self.rad_per_count
        return round(q) if self._round else math.floor(q)

    def record_event(self, kind: str, now: float, **data: object) -> None:
        """A device event (a fault raised, the master lost): kept in ``events``, shown to ``on_event``."""
        self.events.append((now, kind, data))
        if self.on_event is not None:
            self.on_event(kind, now, data)
