"""Device profiles: one package per kind of hardware behind the loop (``--hardware NAME``).

A profile package ``rig.drivers.profiles.<name>`` holds its device helpers; its ``profile`` module
defines

* ``System``: a :class:`rig.drivers.system.SystemInterface` for one bus of its devices;
* ``CONFIG_FILE``: the file in the config directory that describes its bus (ids, objects...);
* ``load_config(path)``: that file, validated, as the object ``System`` takes;
* ``rig_filters(config)``: the kernel receive filters for the frames the rig consumes;
* ``used_ids(config)``: every CAN id the profile puts on the bus → frame name (collision checks, logs);
* ``counts_per_rev(config)``, ``bitrate(config)``: encoder resolution and bus bitrate;
* ``input_mode(config)``: the plant's input, ``voltage`` or ``torque`` (an identified plant's mode);
* optionally ``with_plant(config, plant)``: the config using the model's resolved plant (cia402's
  torque conversion takes its motor constants from it).

Profiles are found by package name, so a new one is one new package plus its config file.
"""
from __future__ import annotations

import importlib
import pkgutil
import re
from types import ModuleType

DEFAULT_PROFILE = "rig_nodes"
_NAME = re.compile(r"^[a-z][a-z0-9_]{0,39}$")


def available() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(__path__) if m.ispkg and not m.name.startswith("_"))


def load_profile(name: str) -> ModuleType:
    """The ``profile`` module of profile ``name``; ValueError (one line, listing the choices) if there is none."""
    if not isinstance(name, str) or not _NAME.match(name) or name not in available():
        raise ValueError(f"unknown hardware profile {str(name)[:40]!r} (choose from {', '.join(available())})")
    return importlib.import_module(f"{__name__}.{name}.profile")
