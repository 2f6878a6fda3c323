"""rig.yaml, read the same way by the rig and by ``sim-device``: its ``plant:`` section (the
parameters of eq. 8, rig.plant) and beside it only ``hardware``, the device profile's name, and
``encoder`` (the rig's reading of the encoder, rig.config.schema.EncoderConfig: the simulator
never reads it, its mounting is sim.yaml's)."""
from __future__ import annotations

from typing import Any

from rig.plant import PendulumParams

from rig.config_io.strict_yaml import ConfigError, load_dataclass, only_section, short

__all__ = ["params_from"]


def params_from(data: dict[str, Any], source: str) -> PendulumParams:
    """rig.yaml's mapping → PendulumParams: its ``plant:`` section; beside it only ``hardware``
    (the device profile's name, checked where the profile is chosen) and ``encoder`` (the rig's)."""
    hardware = data.get("hardware", "")
    if not isinstance(hardware, str):
        raise ConfigError(source, "hardware", f"expected a profile name, got {short(hardware)}")
    return load_dataclass(PendulumParams, only_section(data, "plant", source, ("hardware", "encoder")), source, "plant")
