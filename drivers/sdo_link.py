"""canopen's SDO client fed from the rig's own ``recv``: no thread, no canopen Notifier.

Used by the cia402 profile's bring-up and by ``rig probe``'s bus scan (rig.drivers.scan).
canopen's ``Network.connect()`` would start a Notifier thread that steals frames from the loop's
``recv``; its SDO client waits on a queue only that Notifier fills, never retries
(``MAX_RETRIES = 1``) and times out after 0.3 s. Here its ``read_response`` is replaced by one
that pumps the bus itself, with the caller's timeout and retries, and the frames canopen has no
use for go to the caller's ``other``.
"""
from __future__ import annotations

import struct
import time
from typing import Callable

import can
import canopen
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from rig.drivers.eds import load_od


class SdoLink:
    """canopen's SDO client fed from the rig's own ``recv`` (no thread, no Notifier)."""

    def __init__(self, bus: can.BusABC, timeout: float, retries: int,
                 other: Callable[[can.Message], None], idle: Callable[[], None]) -> None:
        self.bus = bus
        self.network = canopen.Network(bus)     # never connect()ed: no Notifier
        self.timeout, self.retries = timeout, retries
        self.other, self.idle = other, idle      # frames canopen has no use for; periodic duties
        self.transfers = 0

    def add(self, node_id: int, eds: str | None) -> canopen.RemoteNode:
        """A node with the object dictionary of ``eds``, or with an empty one (``eds`` None: a node
        found on the bus, read as raw bytes)."""
        od = load_od(eds, node_id) if eds is not None else canopen.ObjectDictionary()
        node = canopen.RemoteNode(node_id, od)
        self.network.add_node(node)
        sdo = node.sdo
        sdo.RESPONSE_TIMEOUT, sdo.MAX_RETRIES = self.timeout, self.retries
        sdo.read_response = lambda sdo=sdo: self._read_response(sdo)
        return node

    def pump(self, msg: can.Message) -> None:
        if not (msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id):
            self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)
        self.other(msg)

    def _read_response(self, sdo) -> bytes:
        """As SdoClient.read_response, but receiving from the bus itself until the answer is in."""
        self.transfers += 1
        deadline = time.perf_counter() + self.timeout
        while sdo.responses.empty():
            self.idle()
            remaining = deadline - time.perf_counter()
            msg = self.bus.recv(min(remaining, 0.005)) if remaining > 0 else None
            if msg is None:
                if remaining <= 0 or getattr(getattr(self.bus, "wire", None), "closed", False):
                    raise SdoCommunicationError("No SDO response received")
                continue
            self.pump(msg)
        response = sdo.responses.get_nowait()
        if response[0] == 0x80:
            raise SdoAbortedError(struct.unpack_from("<L", response, 4)[0])
        return response
