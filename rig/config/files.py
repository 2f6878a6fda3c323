"""A config directory, read once: the four YAML files (control, rig, can, sim) and what else it holds.

``ConfigFiles`` is plain data (it pickles), so a sweep reads a directory once and ships it to its
workers; rig.config.load builds the run's configuration from it.
"""
from __future__ import annotations

import contextlib
import dataclasses
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from rig.config_io.strict_yaml import ConfigError, parse_mapping, read_text

CONFIG_FILES = ("control.yaml", "rig.yaml", "can.yaml", "sim.yaml")
EXTRA_FILES_MAX_BYTES = 16 * 1024 * 1024   # what a config directory may carry beside the four


def plain_copy(x: Any) -> Any:
    """Deep copy of YAML data (dicts, lists, scalars): much cheaper than copy.deepcopy."""
    if isinstance(x, dict):
        return {k: plain_copy(v) for k, v in x.items()}
    if isinstance(x, list):
        return [plain_copy(v) for v in x]
    return x


def _other_files(directory: Path) -> dict[str, bytes]:
    """The directory's other regular files (no Python, caches or hidden files), size-capped."""
    out: dict[str, bytes] = {}
    total = 0
    for path in sorted(directory.rglob("*")):
        rel = path.relative_to(directory)
        if not path.is_file() or rel.as_posix() in CONFIG_FILES or path.suffix in (".py", ".pyc") or \
                any(part.startswith(".") or part == "__pycache__" for part in rel.parts):
            continue
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ConfigError(str(path), "", f"cannot read it ({exc.strerror or exc})") from None
        total += len(data)
        if total > EXTRA_FILES_MAX_BYTES:
            raise ConfigError(str(directory), "", f"more than {EXTRA_FILES_MAX_BYTES >> 20} MiB of files: "
                                                  "a config directory holds configs and EDS files only")
        out[rel.as_posix()] = data
    return out


@dataclass(frozen=True)
class ConfigFiles:
    """The four config files of a directory, read and parsed once (plain data: it pickles, so a
    sweep ships it to worker processes or Ray nodes that do not share the directory)."""

    directory: Path
    texts: dict[str, str]
    mappings: dict[str, dict[str, Any]]
    # every other file of the directory (relative POSIX path → bytes): what a profile reads beside
    # the four (cia402.yaml, its EDS files), so a node without the directory has them too
    extra: dict[str, bytes] = dataclasses.field(default_factory=dict)

    @classmethod
    def read(cls, directory: Path | str) -> "ConfigFiles":
        d = Path(directory)
        if not d.is_dir():
            raise ConfigError(str(d), "", "config directory not found")
        texts = {name: read_text(d / name) for name in CONFIG_FILES}
        mappings = {name: parse_mapping(texts[name], str(d / name)) for name in CONFIG_FILES}
        return cls(directory=d, texts=texts, mappings=mappings, extra=_other_files(d))

    def present(self) -> bool:
        """The directory is here, with these very files (a shared or identical file system)."""
        try:
            return all(read_text(self.directory / n) == t for n, t in self.texts.items()) and \
                all((self.directory / rel).read_bytes() == data for rel, data in self.extra.items())
        except (OSError, ConfigError):
            return False

    @contextlib.contextmanager
    def localized(self) -> Iterator["ConfigFiles"]:
        """These files on this machine: themselves when :meth:`present`, else a temporary copy of
        the directory (a Ray node of another machine), removed afterwards."""
        if self.present():
            yield self
            return
        with tempfile.TemporaryDirectory(prefix="rig-config-") as tmp:
            root = Path(tmp)
            for name, text in self.texts.items():
                (root / name).write_text(text, encoding="utf-8")
            for rel, data in self.extra.items():
                target = root / rel
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(data)
            yield dataclasses.replace(self, directory=root)

    def source(self, name: str) -> str:
        return str(self.directory / name)

    def copies(self) -> dict[str, dict[str, Any]]:
        """Fresh copies of the parsed mappings (a load may edit them: overrides, design-only gains)."""
        return {name: plain_copy(m) for name, m in self.mappings.items()}


__all__ = ["CONFIG_FILES", "ConfigFiles", "plain_copy"]
