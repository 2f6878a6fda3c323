"""Issue 22: pydantic v2 (strict) against msgspec on the rig's configs — import cost and error messages.

    python benchmarks/config_library.py          # the table of docs/benchmarks.md "Config library choice"

(a) import cost: in a fresh interpreter that has already imported the third-party packages
`rig run` imports (numpy, scipy, yaml, python-can, mcap, canopen), the time to import the
library (median of 11 processes);
(b) the first error each library reports (the data as parsed, so the YAML layer's own checks
such as integers wider than 64 bits, rig.config_io.strict_yaml, are not in play) for the same ten bad inputs of control.yaml's
``loop``/``controller`` sections, validated into our own (stdlib) dataclasses: pydantic through
``TypeAdapter.validate_json`` with ``strict=True, extra="forbid", allow_inf_nan=False``; msgspec
through ``msgspec.convert(..., strict=True)``; and the line rig prints for it now.
"""
from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
from dataclasses import dataclass
from typing import Annotated, Literal

import msgspec
from pydantic import ConfigDict, TypeAdapter, ValidationError

from rig.config.schema import ControllerConfig, LoopConfig
from rig.config_io.strict_yaml import ConfigError, load_dataclass

@dataclass(frozen=True)
class PFile:                       # pydantic: constraints as Field, config on the outer type
    __pydantic_config__ = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)
    loop: LoopConfig
    controller: ControllerConfig


@dataclass(frozen=True)
class MLoop:                       # msgspec: its own constraint type (Meta)
    period: Annotated[float, msgspec.Meta(ge=1e-5, le=0.1)] = 0.001
    duration: Annotated[float, msgspec.Meta(gt=0)] = 10.0
    clock: Literal["real", "sim"] = "real"
    max_missed_in_row: Annotated[int, msgspec.Meta(ge=1)] = 10


@dataclass(frozen=True)
class MController:
    gains: tuple[float, float]



@dataclass(frozen=True)
class MFile:
    loop: MLoop
    controller: MController


@dataclass(frozen=True)
class RFile:
    loop: LoopConfig
    controller: ControllerConfig



# what `rig run` imports of third-party code before any config is loaded (rig itself now imports
# pydantic, so the library is timed after these, not after rig)
IMPORT = ("import time, numpy, scipy.linalg, yaml, can, mcap, canopen; t = time.perf_counter(); {imp}; "
          "print((time.perf_counter() - t) * 1e3)")
LIBS = {"pydantic": "from pydantic import TypeAdapter, ValidationError, Field, ConfigDict",
        "msgspec": "import msgspec; msgspec.convert, msgspec.Meta"}


def import_ms(imp: str, n: int = 11) -> float:
    return statistics.median(float(subprocess.run([sys.executable, "-c", IMPORT.format(imp=imp)], check=True,
                                                  capture_output=True, text=True).stdout) for _ in range(n))


def cases() -> dict[str, dict]:
    ok = {"loop": {"period": 0.001, "duration": 5.0}, "controller": {"gains": [940.5, 23.0]}}

    def bad(section: str | None, key: str, value: object) -> dict:
        d = json.loads(json.dumps(ok))
        if section is None:
            d.pop(key)
        else:
            d[section][key] = value
        return d
    return {"wrong type": bad("loop", "period", "fast"), "out of range": bad("loop", "period", 0.5),
            "unknown field": bad("loop", "perod", 0.001), "missing section": bad(None, "controller", None),
            "nested field": bad("controller", "gains", [1.0, "a"]),
            "bool for int": bad("loop", "max_missed_in_row", True), "NaN": bad("loop", "duration", math.nan),
            "huge int": bad("loop", "max_missed_in_row", 10 ** 30), "list for scalar": bad("loop", "period", [0.001]),
            "bad Literal": bad("loop", "clock", "wall")}


def main() -> None:
    print("| library | import after `rig run`'s own imports (median of 11) |\n|---|---|")
    for name, imp in LIBS.items():
        print(f"| {name} | {import_ms(imp):.1f} ms |")
    ta = TypeAdapter(PFile)
    print("\n| bad input | pydantic 2 (strict, JSON mode) | msgspec (strict) | rig now (pydantic + our wording) |")
    print("|---|---|---|---|")
    for what, data in cases().items():
        try:
            ta.validate_json(json.dumps(data))
            p = "**accepted**"
        except ValidationError as exc:
            e = exc.errors()[0]
            p = f"`{'.'.join(map(str, e['loc']))}`: {e['msg']}"
        try:
            msgspec.convert(data, MFile, strict=True)
            m = "**accepted**"
        except msgspec.ValidationError as exc:
            m = str(exc)
        try:
            load_dataclass(RFile, data, "control.yaml")
            r = "**accepted**"
        except ConfigError as exc:
            r = str(exc)
        print(f"| {what} | {p} | {m} | {r} |".replace("\n", " "))


if __name__ == "__main__":
    main()
