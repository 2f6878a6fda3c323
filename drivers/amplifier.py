"""Driver for the CANopen servo amplifier: voltage command out, status/EMCY/heartbeat in."""
from __future__ import annotations

from dataclasses import dataclass

import can

from .node import NodeMonitor
from .protocol import (CW_ENABLE_OPERATION, CW_FAULT_RESET, CW_SHUTDOWN, SW_FAULT, SW_OPERATION_ENABLED,
                       SW_VOLTAGE_LIMIT, CanLayout)


@dataclass
class AmplifierStatus:
    statusword: int = 0
    current: float = 0.0     # A
    voltage: float = 0.0     # V actually applied
    timestamp: float = 0.0

    @property
    def enabled(self) -> bool:
        return bool(self.statusword & SW_OPERATION_ENABLED)

    @property
    def fault(self) -> bool:
        return bool(self.statusword & SW_FAULT)

    @property
    def limiting(self) -> bool:
        return bool(self.statusword & SW_VOLTAGE_LIMIT)


class AmplifierDriver(NodeMonitor):
    """Sends RPDO commands and tracks the amplifier's reported state.

    The command frame is one reused ``can.Message`` whose data is rewritten in place, so the
    1 kHz path does not build a message per tick (python-can buses copy or serialise on send).
    """

    def __init__(self, layout: CanLayout, bus: can.BusABC) -> None:
        self.layout = layout
        self.bus = bus
        self._cmd = layout.amplifier_command
        self._status = layout.amplifier_status
        super().__init__(layout.amplifier_heartbeat, layout.amplifier_emcy)
        self._lo = -0x8000 * self._cmd.scales[1]
        self._hi = 0x7FFF * self._cmd.scales[1]
        self._inv_scale = 1.0 / self._cmd.scales[1]
        self._msg = can.Message(arbitration_id=self._cmd.cob_id, is_extended_id=False,
                                data=bytearray(self._cmd.dlc))
        self.controlword = CW_SHUTDOWN
        self.status = AmplifierStatus()
        self.last_command = 0.0
        # statusword → (enabled, fault, limiting, state name), filled by the profile that decodes it
        self.status_bits: dict[int, tuple[bool, bool, bool, str]] = {}

    @property
    def ids(self) -> list[int]:
        return [self._status.cob_id, self._emcy.cob_id, self._hb.cob_id]

    def send(self, voltage: float) -> None:
        """Send the current controlword with ``voltage`` (saturated to the 16-bit field)."""
        v = self._hi if voltage > self._hi else self._lo if voltage < self._lo else voltage
        self._cmd.struct.pack_into(self._msg.data, 0, self.controlword, round(v * self._inv_scale))
        self.last_command = v
        self.bus.send(self._msg)

    def enable(self, voltage: float = 0.0) -> None:
        self.controlword = CW_ENABLE_OPERATION
        self.send(voltage)

    def disable(self) -> None:
        self.controlword = CW_SHUTDOWN
        self.send(0.0)

    def reset_fault(self) -> None:
        self.controlword = CW_FAULT_RESET
        self.send(0.0)
        self.controlword = CW_SHUTDOWN

    def handle_status(self, data: bytes | bytearray, timestamp: float) -> AmplifierStatus | None:
        if len(data) != self._status.dlc:
            self.malformed += 1
            return None
        sw, i_raw, v_raw = self._status.unpack(data)
        s = self.status
        s.statusword, s.current, s.voltage, s.timestamp = (
            sw, i_raw * self._status.scales[1], v_raw * self._status.scales[2], timestamp)
        self.frames += 1
        return s
