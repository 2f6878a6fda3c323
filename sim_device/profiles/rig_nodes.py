"""The rig's own layout (configs/can.yaml) played by :class:`rig.sim_device.device.SimDevice`."""
from __future__ import annotations

from rig.drivers.bus import id_filters
from rig.drivers.profiles.rig_nodes.protocol import CanLayout

from rig.sim_device.device import SimDevice as Device

__all__ = ["Device", "device_filters"]


def device_filters(layout: CanLayout) -> list[dict]:
    return id_filters(layout.ids("sync", "amplifier_command", "nmt", "master_heartbeat"))
