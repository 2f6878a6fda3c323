"""The simulated side of each device profile (``sim-device --hardware NAME``).

A module ``rig.sim_device.profiles.<name>`` (the same name as its rig-side profile in
``rig.drivers.profiles``) defines ``Device`` — the simulated nodes, taking
``(hw_config, params, sim_config, clock, period, send, on_event=None)`` with the methods
``boot``, ``handle``, ``poll``, ``due_at``, ``next_timer`` of :class:`rig.sim_device.device.SimDevice`
— and ``device_filters(hw_config)``, the kernel filters for the frames it consumes.
"""
from __future__ import annotations

import importlib
from types import ModuleType

from rig.drivers.profiles import available, load_profile

DEFAULT_DEVICE_PROFILE = "rig_nodes"


def load_device_profile(name: str) -> ModuleType:
    load_profile(name)            # same names, same one-line error for an unknown one
    try:
        return importlib.import_module(f"{__name__}.{name}")
    except ModuleNotFoundError:
        raise ValueError(f"hardware profile {name!r} has no simulated device "
                         f"(profiles: {', '.join(available())})") from None
