"""Declared value types shared by the config files of several parts (CANopen device profiles).

Each is an ``Annotated`` type whose constraint pydantic checks when a config is loaded
(rig.config_io.strict_yaml.load_dataclass); the range is written once, here."""
from __future__ import annotations

from typing import Annotated

from pydantic import Field

NodeId = Annotated[int, Field(ge=1, le=127)]          # a CANopen node id (CiA 301)
HeartbeatMs = Annotated[int, Field(ge=1, le=0xFFFF)]  # a CiA 301 heartbeat time: 16 bits of ms, 0 is off

__all__ = ["HeartbeatMs", "NodeId"]
