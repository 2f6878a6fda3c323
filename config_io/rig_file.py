"""rig.yaml, read the same way by the rig and by ``sim-device``: its ``plant:`` section (the
parameters of eq. 8, rig.plant) and beside it only ``hardware``, the device profile's name."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rig.plant import PendulumParams

from rig.config_io.strict_yaml import load_dataclass

__all__ = ["RigFile", "params_from"]


@dataclass(frozen=True)
class RigFile:
    """rig.yaml's top level. ``hardware`` is checked where the profile is chosen (its default,
    rig.drivers.profiles.DEFAULT_PROFILE, is the drivers' to say)."""

    plant: PendulumParams
    hardware: str = ""


def params_from(data: dict[str, Any], source: str) -> PendulumParams:
    """rig.yaml's mapping → PendulumParams (its ``plant:`` section)."""
    return load_dataclass(RigFile, data, source).plant
