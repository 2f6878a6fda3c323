"""Random mutations of the four config files, and the judge of what loading them did.

Shared by the property tests (tests/test_config_fuzz.py, fixed seeds) and ``tools/fuzz.py
configs`` (long runs, any seed). A mutation is one class of bad input from issue 11 applied to
one copy of configs/; ``judge`` says whether the outcome was handled:

* ``handled``  - a ConfigError whose message is one line naming one of the four files;
* ``ok``       - the config loaded and every value in the files is the value loaded (the
                 rest are defaults the run names, ``RigConfig.defaults``);
* ``silent``   - it loaded, but some value differs from what a file says;
* ``bad message`` - a ConfigError that is not one line naming a file;
* ``traceback``- any other exception.

(``tools/fuzz.py`` adds ``hang``: no outcome within its time limit.)
"""
from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from rig.analysis.stability import stability_problem
from rig.config.files import CONFIG_FILES
from rig.config.load import RigConfig, load_config
from rig.config.overrides import move_options
from rig.config.schema import DEFAULT_CONFIG_DIR
from rig.config_io.strict_yaml import ConfigError

MAX_MESSAGE = 400    # characters: one line an operator reads, however large the bad value


def base_texts(config_dir: Path = DEFAULT_CONFIG_DIR) -> dict[str, str]:
    return {name: (config_dir / name).read_text(encoding="utf-8") for name in CONFIG_FILES}


# ------------------------------------------------------------------ helpers on parsed data

def _paths(data: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (tuple of keys/indices) to a node of the data, the root excluded."""
    out = []
    if isinstance(data, dict):
        for k, v in data.items():
            out.append(prefix + (k,))
            out += _paths(v, prefix + (k,))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out.append(prefix + (i,))
            out += _paths(v, prefix + (i,))
    return out


def _get(data: Any, path: tuple) -> Any:
    for p in path:
        data = data[p]
    return data


def _set(data: Any, path: tuple, value: Any) -> None:
    _get(data, path[:-1])[path[-1]] = value


def _leaves(data: Any, kinds: tuple[type, ...]) -> list[tuple]:
    return [p for p in _paths(data) if isinstance(_get(data, p), kinds) and not isinstance(_get(data, p), bool)]


_Loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_Dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def _load(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)


def _dump(data: Any) -> str:
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, width=1000)


# ------------------------------------------------------------------ the mutation classes

Mutator = Callable[[dict[str, str], random.Random], dict[str, bytes]]


def _one_file(rng: random.Random, texts: dict[str, str]) -> str:
    return rng.choice(sorted(texts))


def _structural(texts: dict[str, str], rng: random.Random,
                change: Callable[[Any, random.Random, str], None], names: tuple[str, ...] = CONFIG_FILES
                ) -> dict[str, bytes]:
    name = rng.choice(names)
    data = _load(texts[name])
    change(data, rng, name)
    return {name: _dump(data).encode("utf-8")}


def non_utf8(texts, rng):
    name = _one_file(rng, texts)
    raw = texts[name].encode()
    i = rng.randrange(len(raw))
    return {name: raw[:i] + bytes([rng.randrange(0x80, 0x100)]) * rng.randint(1, 3) + raw[i:]}


def binary(texts, rng):
    name = _one_file(rng, texts)
    kind = rng.randrange(3)
    if kind == 0:
        return {name: bytes(rng.randrange(256) for _ in range(rng.randint(1, 4000)))}
    if kind == 1:
        return {name: b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR" + bytes(rng.randrange(256) for _ in range(200))}
    raw = texts[name].encode()
    i = rng.randrange(len(raw))
    return {name: raw[:i] + b"\0" + raw[i:]}


def deep_nesting(texts, rng):
    depth = rng.randint(33, 20000)
    opens = [rng.choice("[{") for _ in range(depth)]
    inner = "".join("[" if o == "[" else "{k: " for o in opens) + rng.choice(["1", "x", "[]"]) + \
        "".join("]" if o == "[" else "}" for o in reversed(opens))
    marker = "NESTING_MARKER_VALUE"

    def change(data, rng, name):
        _set(data, rng.choice(_paths(data)), marker)
    out = _structural(texts, rng, change)
    return {name: text.replace(marker.encode(), inner.encode(), 1) for name, text in out.items()}


def alias_bomb(texts, rng):
    def change(data, rng, name):
        width, levels = rng.randint(3, 10), rng.randint(2, 9)
        node: Any = ["lol"] * width
        for _ in range(levels):
            node = [node] * width                     # shared objects: the dumper writes anchors and aliases
        _set(data, rng.choice(_paths(data)), node)
    return _structural(texts, rng, change)


HUGE = [10 ** 400, -10 ** 400, 1e308, -1e308, math.inf, -math.inf, math.nan, 1e-320, 2 ** 63, 2 ** 64, 10 ** 30,
        -(2 ** 63) - 1, 5e-324]


def huge_number(texts, rng):
    def change(data, rng, name):
        paths = _leaves(data, (int, float))
        _set(data, rng.choice(paths), rng.choice(HUGE))
    return _structural(texts, rng, change)


def extreme_value(texts, rng):
    def change(data, rng, name):
        paths = _leaves(data, (int, float))
        p = rng.choice(paths)
        v = _get(data, p)
        r = rng.random()
        if r < 0.2:
            new: Any = 0 if isinstance(v, int) else 0.0
        elif r < 0.35:
            new = -v
        elif isinstance(v, int):
            new = int(v * 10 ** rng.uniform(-6, 12)) if v else rng.randint(-10 ** 9, 10 ** 9)
        else:
            new = (v or 1.0) * 10 ** rng.uniform(-15, 15) * rng.choice([1, -1])
        _set(data, p, new)
    return _structural(texts, rng, change)


def duplicate_key(texts, rng):
    name = _one_file(rng, texts)
    lines = texts[name].splitlines(keepends=True)
    keyed = [i for i, line in enumerate(lines) if ":" in line and not line.lstrip().startswith(("#", "-"))]
    i = rng.choice(keyed)
    dup = lines[i]
    if rng.random() < 0.5 and ": " in dup:          # same key, other value
        key = dup.split(":", 1)[0]
        dup = f"{key}: {rng.choice(['0', '1e3', 'null', 'true', '[1, 2]'])}\n"
    return {name: "".join(lines[:i + 1] + [dup] + lines[i + 1:]).encode()}


def unknown_key(texts, rng):
    def change(data, rng, name):
        maps = [()] + [p for p in _paths(data) if isinstance(_get(data, p), dict)]
        target = _get(data, rng.choice(maps))
        target[rng.choice(["gain", "gains2", "Gains", "voltage_limt", "extra", "plant2", "J "])] = rng.choice(
            [1, 2.5, "x", None, [1]])
    return _structural(texts, rng, change)


def remove_key(texts, rng):
    def change(data, rng, name):
        p = rng.choice([p for p in _paths(data) if isinstance(_get(data, p[:-1]), dict)])
        del _get(data, p[:-1])[p[-1]]
    return _structural(texts, rng, change)


def retype(texts, rng):
    def change(data, rng, name):
        p = rng.choice(_paths(data))
        _set(data, p, rng.choice(["text", "", [1, 2], [], {"a": 1}, {}, None, True, False, 3, 2.5, "0x10",
                                  "1e3", [[1, 2], [3]]]))
    return _structural(texts, rng, change)


def empty_file(texts, rng):
    return {_one_file(rng, texts): rng.choice([b"", b"# nothing here\n", b"---\n", b"\n\n", b"~\n", b"null\n"])}


def truncate(texts, rng):
    name = _one_file(rng, texts)
    raw = texts[name].encode()
    return {name: raw[:rng.randrange(len(raw))]}


FIELD_TYPES = ["bytes0", "bytes9", "bytes", "u64", "i8", "u8", "u16", "i16", "u32", "i32", "f32", "f64", "s8",
               "bytes5", "bytes8", "u1", "", "bytes-1", "bytes٣"]


def can_field(texts, rng):
    def change(data, rng, name):
        frame = rng.choice(sorted(data["frames"]))
        fields = data["frames"][frame]["fields"]
        r = rng.randrange(6)
        if r == 0 and fields:
            del fields[rng.randrange(len(fields))]
        elif r == 1 and fields:
            fields[rng.randrange(len(fields))]["type"] = rng.choice(FIELD_TYPES)
        elif r == 2:
            data["frames"][frame]["fields"] = []
        elif r == 3:
            del data["frames"][frame]
        elif r == 4 and fields:
            fields[rng.randrange(len(fields))]["name"] = rng.choice(["value", "volts", "pos", "code"])
        else:
            fields.append({"name": "extra", "type": rng.choice(FIELD_TYPES)})
    return _structural(texts, rng, change, ("can.yaml",))


def can_ids(texts, rng):
    def change(data, rng, name):
        frames, nodes = data["frames"], data["nodes"]
        r = rng.randrange(5)
        if r == 0:
            a, b = rng.sample(sorted(frames), 2)
            frames[a]["cob_id"] = frames[b]["cob_id"]
        elif r == 1:
            node = rng.choice(sorted(nodes))
            frames[rng.choice(sorted(frames))]["cob_id"] = rng.choice([0x580, 0x600, 0x700, 0x080]) + nodes[node]
        elif r == 2:
            a, b = rng.sample(sorted(nodes), 2)
            nodes[a] = nodes[b]
        elif r == 3:
            nodes[rng.choice(sorted(nodes))] = rng.choice([0, 128, 255, -1, 0x7F, 0x3F])
        else:
            data["encoder_counts_per_rev"] = rng.choice([0, 1, 3, 10 ** 12, 2 ** 31, 2 ** 24, 2 ** 24 + 1, 40000])
    return _structural(texts, rng, change, ("can.yaml",))


MUTATORS: dict[str, Mutator] = {
    "non-UTF-8": non_utf8, "binary": binary, "deep nesting": deep_nesting, "alias bomb": alias_bomb,
    "huge number": huge_number, "extreme value": extreme_value, "duplicate key": duplicate_key,
    "unknown key": unknown_key, "removed key": remove_key, "retyped value": retype, "empty file": empty_file,
    "truncated file": truncate, "can.yaml field": can_field, "can.yaml ids": can_ids,
}
CLASSES = tuple(MUTATORS)


def write_mutant(directory: Path, texts: dict[str, str], changed: dict[str, bytes]) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    for name in CONFIG_FILES:
        (directory / name).write_bytes(changed.get(name, texts[name].encode("utf-8")))
    return directory


def mutate(texts: dict[str, str], cls: str, seed: int) -> dict[str, bytes]:
    return MUTATORS[cls](texts, random.Random(seed))


# ------------------------------------------------------------------ the judge

@dataclass(frozen=True)
class Outcome:
    kind: str          # handled | ok | silent | bad message | traceback
    detail: str


def _same(file_value: Any, loaded: Any) -> bool:
    if isinstance(file_value, dict):
        return isinstance(loaded, dict) and all(k in loaded and _same(v, loaded[k]) for k, v in file_value.items())
    if isinstance(file_value, (list, tuple)):
        return isinstance(loaded, (list, tuple)) and len(file_value) == len(loaded) and \
            all(_same(a, b) for a, b in zip(file_value, loaded))
    if isinstance(file_value, bool) or isinstance(loaded, bool):
        return file_value is loaded
    if isinstance(file_value, (int, float)) and isinstance(loaded, (int, float)):
        return float(file_value) == float(loaded)
    return file_value == loaded


def values_as_in_files(cfg: RigConfig) -> str | None:
    """None if every value the four files set is the value loaded; else the first that is not."""
    resolved = cfg.resolved()
    views = {"control.yaml": resolved["control"], "rig.yaml": {"plant": resolved["plant"], "hardware": resolved["hardware"],
                                                               "encoder": resolved["encoder"]},
             "can.yaml": resolved["can"], "sim.yaml": resolved["sim"]}
    for name in CONFIG_FILES:
        data = _load(cfg.files[name])
        if name == "control.yaml":
            move_options(data, name)        # sensing.options.edge.window is loaded as sensing.edge_window
        for key, value in data.items():
            if not _same(value, views[name].get(key)):
                return f"{name}: {key}: file says {str(value)[:80]}, loaded {str(views[name].get(key))[:80]}"
    return None


def judge_error(exc: ConfigError, directory: Path) -> Outcome:
    msg = str(exc)
    names = [str(directory / n) for n in CONFIG_FILES]
    if "\n" in msg or len(msg) > MAX_MESSAGE or not any(msg.startswith(n + ":") for n in names):
        return Outcome("bad message", msg[:200])
    return Outcome("handled", msg)


def judge(directory: Path) -> Outcome:
    """Load the directory as `rig run` would (config, then the closed-loop check)."""
    try:
        cfg = load_config(directory)
        problem = stability_problem(cfg)
        if problem:
            raise ConfigError(str(directory / "control.yaml"), *problem)
    except ConfigError as exc:
        return judge_error(exc, directory)
    except Exception as exc:                        # noqa: BLE001 - what the fuzzer is looking for
        return Outcome("traceback", f"{type(exc).__name__}: {str(exc)[:160]}")
    wrong = values_as_in_files(cfg)
    return Outcome("silent", wrong) if wrong else Outcome("ok", "")
