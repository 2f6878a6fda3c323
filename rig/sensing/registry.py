"""The registry of sensing schemes: everything that lists or builds schemes asks here.

Two sources, both read once per process:

* the modules of :mod:`rig.sensing.schemes` (found by module, like rig.drivers.profiles): each
  declares ``SCHEMES``, a tuple of :class:`~rig.sensing.base.Scheme`;
* the entry-point group ``rig.sensing`` (python-can's plugin convention, as its ``can.interface``
  group): other installed packages ship schemes without editing rig.  An entry point names a
  module (``mymod``) or an object in it (``mymod:SCHEMES``, or one ``Scheme``); its name is
  informational, the Scheme's ``name`` is what ``--sensing`` takes.

A scheme module that fails to import, or two schemes of one name, is an error naming the module:
a scheme the user asked for must not silently vanish.
"""
from __future__ import annotations

import functools
import importlib
import pkgutil
import re
from importlib.metadata import entry_points
from typing import Any, Iterable

from rig.sensing import schemes as _builtin
from rig.sensing.base import Scheme, SchemeInputs, Sensing, SensingConfig

ENTRY_POINT_GROUP = "rig.sensing"
_NAME = re.compile(r"^[a-z][a-z0-9_+\-]{0,39}$")


class SchemeRegistryError(RuntimeError):
    """A scheme module that cannot be loaded or declares something else than schemes."""


def _declared(obj: Any, where: str) -> tuple[Scheme, ...]:
    if isinstance(obj, Scheme):
        return (obj,)
    found = getattr(obj, "SCHEMES", obj)
    if isinstance(found, (tuple, list)) and found and all(isinstance(s, Scheme) for s in found):
        return tuple(found)
    raise SchemeRegistryError(f"sensing scheme plugin {where}: expected SCHEMES, a tuple of "
                              f"rig.sensing.base.Scheme, got {type(found).__name__}")


def _builtin_modules() -> Iterable[tuple[str, Any]]:
    for m in sorted(pkgutil.iter_modules(_builtin.__path__), key=lambda m: m.name):
        if not m.name.startswith("_"):
            name = f"{_builtin.__name__}.{m.name}"
            yield name, importlib.import_module(name)


def _plugins() -> Iterable[tuple[str, Any]]:
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        where = f"{ep.name} = {ep.value} (entry point group {ENTRY_POINT_GROUP})"
        try:
            yield where, ep.load()
        except Exception as exc:              # a broken plugin names itself, it does not vanish
            raise SchemeRegistryError(f"sensing scheme plugin {where}: cannot be loaded: "
                                      f"{type(exc).__name__}: {exc}") from None


@functools.lru_cache(maxsize=1)
def _registry() -> dict[str, Scheme]:
    found: dict[str, tuple[Scheme, str]] = {}
    for where, obj in (*_builtin_modules(), *_plugins()):
        for s in _declared(obj, where):
            if not _NAME.match(s.name):
                raise SchemeRegistryError(f"sensing scheme plugin {where}: bad scheme name {s.name[:40]!r} "
                                          f"(lower case letters, digits, _ + -)")
            if s.name in found:
                raise SchemeRegistryError(f"sensing scheme {s.name!r} is declared twice: by {found[s.name][1]} "
                                          f"and by {where}")
            found[s.name] = (s, where)
    ordered = sorted(found.values(), key=lambda sw: (sw[0].order, sw[0].name))
    return {s.name: s for s, _ in ordered}


def reload() -> None:
    """Forget what was found (a test that installs a plugin in-process)."""
    _registry.cache_clear()


def names() -> tuple[str, ...]:
    """Every scheme's name, the paper's four first (``--sensing all``, the study tables)."""
    return tuple(_registry())


def paper_names() -> tuple[str, ...]:
    return tuple(n for n, s in _registry().items() if s.paper)


def linear_names() -> tuple[str, ...]:
    """The schemes that contribute a stage to the linear loop model (rig/analysis/margins.py)."""
    return tuple(n for n, s in _registry().items() if s.loop_stage is not None)


def get(name: str) -> Scheme:
    """The scheme ``name``; ValueError (one line, listing the choices) if there is none."""
    reg = _registry()
    if not isinstance(name, str) or name not in reg:
        raise ValueError(f"unknown sensing scheme {str(name)[:40]!r} (choose from {', '.join(reg)})")
    return reg[name]


def check_options(by_scheme: dict[str, Any] | None) -> None:
    """control.yaml's ``sensing.options`` (scheme name → that scheme's options): every entry names
    a scheme that takes options and loads into them; ValueError ``options.NAME...: problem``."""
    for name, data in (by_scheme or {}).items():
        try:
            spec = get(name)
        except ValueError as exc:
            raise ValueError(f"options: {exc}") from None
        if spec.options is None:
            raise ValueError(f"options: sensing scheme {name} takes no options")
        _load(spec, data)


def _load(spec: Scheme, data: Any) -> Any:
    from rig.config_io.strict_yaml import load_dataclass      # a ConfigError is a ValueError "options.NAME.field: problem"
    options = load_dataclass(spec.options, {} if data is None else data, "", f"options.{spec.name}")
    check = getattr(options, "validate", None)       # a plugin written before declared constraints
    if callable(check):
        try:
            check()
        except ValueError as exc:
            raise ValueError(f"options.{spec.name}.{exc}") from None
    return options


def load_options(scheme: Scheme, by_scheme: dict[str, Any] | None) -> Any:
    """The scheme's own options object from control.yaml's ``sensing.options`` (keyed by scheme
    name, so one config holds the options of several schemes): its ``options`` dataclass, with its
    defaults where the file says nothing; None for a scheme that declares none."""
    if scheme.options is None:
        return None
    return _load(scheme, (by_scheme or {}).get(scheme.name))


def make_sensing(scheme: str, period: float, cfg: SensingConfig = SensingConfig(), *,
                 resolution: float | None = None, plant: Any = None, options: Any = None) -> Sensing:
    """Build the scheme ``scheme`` through its declared factory.

    The filter settings are validated for every scheme, not only the filtered ones: one
    config is normally swept over all schemes (Table 2), so a bad cutoff is a bug even when
    the current scheme would not use it.  What a scheme ``needs`` (the encoder ``resolution``
    in rad per count, the ``plant`` parameters of eq. 8) is refused by name when missing.
    ``options``: the scheme's options object, or a mapping (scheme name → options) to load it
    from (None: its defaults).
    """
    from rig.sensing.blocks import check_cutoff, check_period
    spec = get(scheme)
    period = check_period(period)
    check_cutoff(cfg.filter_cutoff_hz, period, "filter_cutoff_hz")
    if "resolution" in spec.needs and resolution is None:
        raise ValueError(f"sensing scheme {scheme!r} needs the encoder resolution (rad per count)")
    if "plant" in spec.needs and plant is None:
        raise ValueError(f"sensing scheme {scheme!r} needs the plant parameters (rig.yaml)")
    if spec.options is not None and not isinstance(options, spec.options):
        options = load_options(spec, options)
    return spec.build(SchemeInputs(period, cfg, resolution, plant, options))


def loop_stage(scheme: str, period: float, cfg: SensingConfig, options: Any = None) -> tuple[Any, Any] | None:
    """S(z) = (num, den) of ``scheme`` in the linear loop model, or None (not LTI)."""
    spec = get(scheme)
    if spec.loop_stage is None:
        return None
    if spec.options is not None and not isinstance(options, spec.options):
        options = load_options(spec, options)
    return spec.loop_stage(period, cfg, options)


def describe() -> list[tuple[str, str]]:
    """(name, summary) of every scheme, for help texts and docs."""
    return [(n, s.summary) for n, s in _registry().items()]


__all__ = ["ENTRY_POINT_GROUP", "SchemeRegistryError", "names", "paper_names", "linear_names", "get",
           "make_sensing", "loop_stage", "load_options", "check_options", "describe", "reload"]
