"""Shared test helpers: a config copy in a temp dir, with overrides."""
from __future__ import annotations

import shutil
from pathlib import Path

import yaml

from rig.config.load import RigConfig, load_config
from rig.config.schema import DEFAULT_CONFIG_DIR


def config_dir_copy(tmp_path: Path, **edits: dict) -> Path:
    """Copy configs/ to tmp_path/configs; ``edits`` maps file stem → nested dict merged into it."""
    d = tmp_path / "configs"
    shutil.copytree(DEFAULT_CONFIG_DIR, d)
    for stem, changes in edits.items():
        path = d / f"{stem}.yaml"
        data = yaml.safe_load(path.read_text())
        _merge(data, changes)
        path.write_text(yaml.safe_dump(data, sort_keys=False))
    return d


def _merge(base: dict, changes: dict) -> None:
    for k, v in changes.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            _merge(base[k], v)
        else:
            base[k] = v


def lockstep_config(duration: float = 3.0, scheme: str = "foh", direction_check: bool = False,
                    **loop: object) -> RigConfig:
    """The packaged config in lockstep. The loop's tests time their faults in the device's SYNCs
    from the first, so the bring-up direction check (on in configs/control.yaml, several seconds
    of device time before the loop) is off unless asked for: tests/test_polarity.py tests it."""
    cfg = load_config()
    return cfg.replace(loop={"clock": "sim", "duration": duration, **loop}, sensing={"scheme": scheme},
                       direction_check={"enabled": direction_check})
