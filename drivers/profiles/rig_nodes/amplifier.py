"""Driver for the CANopen servo amplifier: voltage command out, EMCY/heartbeat in."""
from __future__ import annotations

import can

from rig.drivers.profiles.rig_nodes.node import NodeMonitor
from rig.drivers.profiles.rig_nodes.protocol import CW_ENABLE_OPERATION, CW_SHUTDOWN, CanLayout


class AmplifierDriver(NodeMonitor):
    """Sends RPDO commands; counts the amplifier's heartbeats and EMCYs (its status frame the
    profile decodes itself, into ``status_bits``).

    The command frame is one reused ``can.Message`` whose data is rewritten in place, so the
    1 kHz path does not build a message per tick (python-can buses copy or serialise on send).
    """

    def __init__(self, layout: CanLayout, bus: can.BusABC) -> None:
        self.layout = layout
        self.bus = bus
        self._cmd = layout.amplifier_command
        super().__init__(layout.amplifier_heartbeat, layout.amplifier_emcy)
        self._lo = -0x8000 * self._cmd.scales[1]
        self._hi = 0x7FFF * self._cmd.scales[1]
        self._inv_scale = 1.0 / self._cmd.scales[1]
        self._msg = can.Message(arbitration_id=self._cmd.cob_id, is_extended_id=False,
                                data=bytearray(self._cmd.dlc))
        self.controlword = CW_SHUTDOWN
        # statusword → (enabled, fault, limiting, state name), filled by the profile that decodes it
        self.status_bits: dict[int, tuple[bool, bool, bool, str]] = {}

    def send(self, voltage: float) -> None:
        """Send the current controlword with ``voltage`` (saturated to the 16-bit field)."""
        v = self._hi if voltage > self._hi else self._lo if voltage < self._lo else voltage
        self._cmd.struct.pack_into(self._msg.data, 0, self.controlword, round(v * self._inv_scale))
        self.bus.send(self._msg)

    def enable(self, voltage: float = 0.0) -> None:
        self.controlword = CW_ENABLE_OPERATION
        self.send(voltage)

    def disable(self) -> None:
        self.controlword = CW_SHUTDOWN
        self.send(0.0)
