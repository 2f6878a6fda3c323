"""What every CANopen node driver tracks alike: its heartbeat (NMT state, age) and its EMCY."""
from __future__ import annotations

from .protocol import FrameCodec


class NodeMonitor:
    """Heartbeat and EMCY bookkeeping shared by the encoder and amplifier drivers."""

    def __init__(self, heartbeat: FrameCodec, emcy: FrameCodec) -> None:
        self._hb = heartbeat
        self._emcy = emcy
        self.frames = 0
        self.malformed = 0
        self.nmt_state: int | None = None
        self.heartbeat_time: float | None = None
        self.emcy_code = 0
        self.emcy_time: float | None = None

    def handle_heartbeat(self, data: bytes | bytearray, timestamp: float) -> None:
        if len(data) != self._hb.dlc:
            self.malformed += 1
            return
        (self.nmt_state,) = self._hb.unpack(data)
        self.heartbeat_time = timestamp

    def handle_emcy(self, data: bytes | bytearray, timestamp: float) -> int | None:
        if len(data) != self._emcy.dlc:
            self.malformed += 1
            return None
        code, _reg, _vendor = self._emcy.unpack(data)
        self.emcy_code, self.emcy_time = code, timestamp
        return code

    def heartbeat_age(self, now: float) -> float | None:
        return None if self.heartbeat_time is None else now - self.heartbeat_time
