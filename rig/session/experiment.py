"""A Table 4 experiment: every sensing scheme in turn, each session logged, then the report.

The experiment file (configs/table4.yaml) is strict like the rig's configs. ``config`` is
resolved against the experiment file's directory, ``output`` against the current one.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from rig.config_io.strict_yaml import load_dataclass, read_yaml

from rig.config.schema import SchemeName
from rig.sensing import registry as sensing_registry


@dataclass(frozen=True)
class ExperimentConfig:
    schemes: Annotated[tuple[SchemeName, ...], Field(min_length=1)] = field(default_factory=sensing_registry.names)  # run in this order
    duration: Annotated[float, Field(gt=0)] = 10.0   # s of control per session
    clock: Literal["auto", "real", "sim"] = "auto"  # auto: sim on the embedded device, real on a bus
    config: str | None = None                     # rig config directory (None: the packaged defaults)
    output: Annotated[str, Field(min_length=1)] = "reports/table4"   # sessions/ and report.md go here
    iface: str | None = None                      # None: the embedded simulated device
    pause: Annotated[float, Field(ge=0)] = 0.0    # s between sessions (a real pendulum comes to rest)

    def resolved_clock(self) -> str:
        if self.clock != "auto":
            return self.clock
        return "sim" if self.iface in (None, "embedded") else "real"


def load_experiment(path: Path | str) -> ExperimentConfig:
    return load_dataclass(ExperimentConfig, read_yaml(path), str(path))


def config_dir(exp: ExperimentConfig, exp_path: Path | str) -> Path | None:
    if exp.config is None:
        return None
    d = Path(exp.config)
    return d if d.is_absolute() else Path(exp_path).resolve().parent / d


def session_path(exp: ExperimentConfig, index: int, scheme: str) -> Path:
    return Path(exp.output) / "sessions" / f"{index:02d}_{scheme.replace('+', '-')}.mcap"
