"""A Table 4 experiment: every sensing scheme in turn, each session logged, then the report.

The experiment file (configs/table4.yaml) is strict like the rig's configs. ``config`` is
resolved against the experiment file's directory, ``output`` against the current one.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from rig.drivers.strict_config import load_dataclass, read_yaml

from ..sensing import registry as sensing_registry


@dataclass(frozen=True)
class ExperimentConfig:
    schemes: tuple[str, ...] = field(default_factory=sensing_registry.names)   # run in this order
    duration: float = 10.0                        # s of control per session
    clock: Literal["auto", "real", "sim"] = "auto"  # auto: sim on the embedded device, real on a bus
    config: str | None = None                     # rig config directory (None: the packaged defaults)
    output: str = "reports/table4"                # sessions/ and report.md go here
    iface: str | None = None                      # None: the embedded simulated device
    pause: float = 0.0                            # s between sessions (a real pendulum comes to rest)

    def validate(self) -> None:
        if not self.schemes:
            raise ValueError("schemes: must list at least one scheme")
        for s in self.schemes:
            try:
                sensing_registry.get(s)
            except ValueError as exc:
                raise ValueError(f"schemes: {exc}") from None
        if not self.duration > 0:
            raise ValueError("duration: must be positive")
        if not self.pause >= 0:
            raise ValueError("pause: must not be negative")
        if not self.output:
            raise ValueError("output: must name a directory")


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
