"""What every CANopen node driver checks alike: its heartbeat and EMCY frames (length; the EMCY code)."""
from __future__ import annotations

from rig.drivers.profiles.rig_nodes.protocol import FrameCodec


class NodeMonitor:
    """Heartbeat and EMCY bookkeeping shared by the encoder and amplifier drivers: malformed frames
    counted, the last EMCY code kept (the safety checks judge it; a heartbeat carries nothing the
    loop reads)."""

    def __init__(self, heartbeat: FrameCodec, emcy: FrameCodec) -> None:
        self._hb = heartbeat
        self._emcy = emcy
        self.frames = 0
        self.malformed = 0
        self.emcy_code = 0

    def handle_heartbeat(self, data: bytes | bytearray, timestamp: float) -> None:
        if len(data) != self._hb.dlc:
            self.malformed += 1

    def handle_emcy(self, data: bytes | bytearray, timestamp: float) -> int | None:
        if len(data) != self._emcy.dlc:
            self.malformed += 1
            return None
        code, _reg, _vendor = self._emcy.unpack(data)
        self.emcy_code = code
        return code
