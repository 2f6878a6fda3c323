"""A python-can bus with the simulated device inside it: lockstep without a thread.

``send`` hands each frame of the rig to the device at once; the device's answers queue up
for ``recv``. In lockstep the device has answered all it ever will for a SYNC by the time
``send`` returns, so an empty queue means the frame is not coming: ``recv`` returns None at
once instead of waiting out a wall-clock timeout. Lost, late or stalled answers therefore
cost no wall time and a faulty run is as deterministic as a clean one.
"""
from __future__ import annotations

from collections import deque
from typing import Any

import can

from drivers.protocol import CanLayout

from .device import SimConfig, SimDevice
from .plant import PendulumParams


class DirectBus(can.BusABC):
    """The rig's end of an in-process bus whose far end is a lockstep SimDevice."""

    def __init__(self, layout: CanLayout, params: PendulumParams, cfg: SimConfig, period: float,
                 can_filters: list[dict[str, Any]] | None = None) -> None:
        self._queue: deque[can.Message] = deque()
        self.device = SimDevice(layout, params, cfg, "sim", period, self._from_device)
        self.channel_info = "direct: lockstep simulated device"
        super().__init__(channel="direct", can_filters=can_filters)
        self.device.boot(0.0)

    def _from_device(self, msg: can.Message) -> None:
        # the device rewrites its message objects in place: queue a copy
        self._queue.append(can.Message(timestamp=self.device.now, arbitration_id=msg.arbitration_id,
                                       is_extended_id=msg.is_extended_id, data=bytes(msg.data),
                                       is_rx=True, channel="direct"))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.device.handle(msg, self.device.t)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self._queue.popleft() if self._queue else None), False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next queued frame that passes the filters, or None at once."""
        queue = self._queue
        while queue:
            msg = queue.popleft()
            if self._matches_filters(msg):
                return msg
        return None

    def shutdown(self) -> None:
        super().shutdown()
        self._queue.clear()
