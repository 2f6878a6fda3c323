"""rig.yaml, read the same way by the rig and by ``sim-device``: its ``plant:`` section (the
parameters of eq. 8, rig.plant, written in place or ``from:`` an identified plant.yaml) and beside
it only ``hardware``, the device profile's name. The plant is resolved by
rig.config_io.plant_source.resolve_plant, the one function every reader goes through."""
from __future__ import annotations

from typing import Any

from rig.plant import PendulumParams

from rig.config_io.plant_source import RigFile, resolve_plant

__all__ = ["RigFile", "params_from"]


def params_from(data: dict[str, Any], source: str, mode: str | None = None) -> PendulumParams:
    """rig.yaml's mapping → the model's PendulumParams (resolve_plant's); ``mode``, the profile's
    input when known, refuses a plant.yaml identified in the other."""
    return resolve_plant(data, source, mode).params
