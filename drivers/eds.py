"""Reading an EDS/DCF file into canopen's object dictionary, for both sides of the bus.

One function, so that every reader (the rig's bring-up and kernel filters, the probe, the
simulated device) turns a file canopen cannot parse into the same one line naming the file,
never a traceback from deep inside canopen's parser.
"""
from __future__ import annotations

from pathlib import Path

import canopen
from canopen import objectdictionary as odt

from rig.config_io.strict_yaml import ConfigError


def load_od(path: Path | str, node_id: int) -> odt.ObjectDictionary:
    """The object dictionary of ``path`` for ``node_id``; ConfigError (one line) if it cannot be read.

    canopen's importer raises whatever its parsers raise (configparser, ValueError, KeyError,
    OSError...), so any exception is a parse error of this file here."""
    try:
        return canopen.import_od(str(path), node_id)
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read EDS/DCF file ({exc.strerror or exc})") from None
    except Exception as exc:     # noqa: BLE001 - canopen's parsers raise many kinds; all mean "not parseable"
        text = str(exc).splitlines()[0] if str(exc) else ""
        raise ConfigError(str(path), "", f"not a readable EDS/DCF file ({type(exc).__name__}: {text})") from None


def object_name(od: odt.ObjectDictionary, index: int, sub: int = 0) -> str:
    """``0xIIII:SS name`` for messages, the EDS's name where it has one."""
    obj = od.get(index)
    if obj is None:
        return f"0x{index:04X}:{sub:02X}"
    if not isinstance(obj, odt.ODVariable) and sub in obj:
        obj = obj[sub]
    return f"0x{index:04X}:{sub:02X} ({obj.name})"


def has_object(od: odt.ObjectDictionary, index: int, sub: int = 0) -> bool:
    """Whether ``od`` declares ``index:sub`` (a variable at sub-index 0, or a record/array's sub)."""
    obj = od.get(index)
    if obj is None:
        return False
    return sub == 0 if isinstance(obj, odt.ODVariable) else sub in obj
