"""What a report says about each session beyond its figures: the conditions it ran under, the
damage found in it, and whether it stopped before its loop ran (bring-up).

Everything comes from the session file alone (its session and result metadata, its resolved
config). A metadata value that should hold JSON but does not is damage of that record: it is
named, and the report goes on with what is intact (never a traceback).
"""
from __future__ import annotations

import json
from typing import Any

from rig.session import schema as S
from rig.session.reader import Session

# the session record's fields that hold JSON, and what each holds when absent
JSON_FIELDS = {"software": {}, "argv": [], "overrides": {}, "set": {}, "frame_names": {}}
# fault settings that only parametrise a fault (not a fault by themselves)
FAULT_PARAMETERS = ("amp_fault_code", "corrupt_kind", "seed")


def meta_json(s: Session, key: str) -> Any:
    """The session record's JSON field ``key`` decoded, or its empty value if absent or damaged
    (:func:`metadata_damage` names the damage)."""
    default = JSON_FIELDS.get(key, {})
    try:
        value = json.loads(s.meta.get(key, json.dumps(default)))
    except ValueError:
        return default
    return value if isinstance(value, type(default)) else default


def metadata_damage(s: Session) -> list[str]:
    """The damaged metadata the reader could not see (a record whose bytes are intact as MCAP but
    whose JSON is not): one item per field, naming the record and field."""
    out = []
    for key, default in JSON_FIELDS.items():
        if key not in s.meta:
            continue
        try:
            value = json.loads(s.meta[key])
        except ValueError:
            out.append(f"metadata record '{S.META_SESSION}' field '{key}' is not JSON")
            continue
        if not isinstance(value, type(default)):
            out.append(f"metadata record '{S.META_SESSION}' field '{key}' is a {type(value).__name__}, "
                       f"not a {type(default).__name__}")
    if s.result is not None and "counters" in s.result:
        try:
            ok = isinstance(json.loads(s.result["counters"]), dict)
        except ValueError:
            ok = False
        if not ok:
            out.append(f"metadata record '{S.META_RESULT}' field 'counters' is not a JSON object")
    return out


def damage_line(s: Session) -> str | None:
    """One line naming the file and its damaged record(s), or None for an intact file. A torn
    file (cut short) is said to be torn; damage inside it is named as damage."""
    problems = metadata_damage(s)
    if s.complete and not problems:
        return None
    where = [] if s.complete else [s.state]
    if s.damage and s.complete:
        where.append("damaged: " + s.damage[0])
    where += [f"damaged: {p}" for p in problems]
    extra = f" (+{len(s.damage) - 1} more)" if len(s.damage) > 1 else ""
    return f"{s.path}: " + "; ".join(where) + extra + f"; {s.n} intact tick rows reported"


def is_damaged(s: Session) -> bool:
    return s.damaged or bool(metadata_damage(s))


def bring_up_stop(s: Session) -> str | None:
    """"stopped in bring-up: REASON" for a run that opened its bus but never ran a tick; else None."""
    r = s.result
    if r is None or r.get(S.RESULT_STAGE) != S.STAGE_BRING_UP:
        return None
    return f"stopped in bring-up: {r.get('reason', '?')}"


def _faults(sim: dict[str, Any]) -> list[str]:
    faults = sim.get("faults") if isinstance(sim, dict) else None
    if not isinstance(faults, dict):
        return []
    active = [f"{k}={v!r}" for k, v in faults.items()
              if k not in FAULT_PARAMETERS and v not in (None, 0, 0.0, [], (), False, "")]
    if active:
        active += [f"{k}={faults[k]!r}" for k in FAULT_PARAMETERS if k in faults]
    return active


def _source(config: dict[str, Any]) -> str:
    """An identified plant's origin (rig.yaml ``plant: {from: ...}``), or "" for rig.yaml's own
    (every session before it had no record: rig.yaml's own)."""
    src = config.get("plant_source")
    if not isinstance(src, dict):
        return ""
    ident = src.get("identified")
    values = ", ".join(f"{k}={v:.6g}" for k, v in ident.items() if isinstance(v, (int, float))) \
        if isinstance(ident, dict) else "?"
    return (f"identified, from {src.get('path', '?')} (sha256 {str(src.get('sha256', '?'))[:12]}, "
            f"{src.get('mode', '?')} mode: {values}) as ")


def _plant(config: dict[str, Any]) -> str:
    model = config.get("plant")
    if not isinstance(model, dict):
        return "?"
    text = _source(config) + ", ".join(f"{k}={v:g}" if isinstance(v, (int, float)) else f"{k}={v}"
                                       for k, v in model.items())
    sim = config.get("sim", {}).get("plant") if isinstance(config.get("sim"), dict) else None
    # a number replaces the model's value; coulomb (the simulator's own friction, which the model's
    # plant.coulomb does not set) differs only when it is not 0
    own = {k: v for k, v in (sim or {}).items() if v is not None and not (k == "coulomb" and v == 0)}
    if own:
        text += "; simulated physics differs: " + ", ".join(f"sim.plant.{k}={v:g}" if isinstance(v, (int, float))
                                                              else f"sim.plant.{k}={v}" for k, v in own.items())
    return text


def conditions(s: Session) -> str:
    """One line: overrides (--set and flags), hardware profile, iface, clock, config folder, rig
    version, the plant the model used and the faults injected."""
    settings = meta_json(s, "set")
    flags = meta_json(s, "overrides")
    sw = meta_json(s, "software")
    config = s.config if isinstance(s.config, dict) else {}
    sets = ", ".join(f"{k}={v!r}" for k, v in settings.items()) or "none"
    flag_text = json.dumps(flags, sort_keys=True, separators=(",", ":")) if flags else "none"
    version = f"{sw.get('rig', '?')} {sw.get('git_commit', '')}".rstrip()
    faults = _faults(config.get("sim", {}))
    return (f"--set {sets}; flags {flag_text}; hardware {config.get('hardware', '?')}; "
            f"iface {s.meta.get('iface', '?')}; clock {s.clock}; config `{s.meta.get('config_dir', '?')}`; "
            f"rig {version}; model plant {_plant(config)}; faults {', '.join(faults) if faults else 'none'}")
