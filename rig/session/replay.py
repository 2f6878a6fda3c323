"""What a logged session can be replayed into.

* ``play``: its frames back onto a bus with their original spacing (or F times faster),
  like can.player, to drive another tool or test a driver.
* ``rerun``: the lockstep session's own config again, logged to a new file and compared
  state by state and frame by frame with the original (a lockstep run is deterministic);
  online-tuning changes it logged are applied again at the ticks they were logged at.
* ``offline_sensing``: a sensing scheme re-run on the logged encoder stream, and what it
  would have estimated against the logged truth and reference (Table 2-style, on real data).
"""
from __future__ import annotations

import dataclasses
import json
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import can
import numpy as np
import yaml

from rig.plant import PendulumParams

from rig.control.law import hold_prediction
from rig.config.files import CONFIG_FILES
from rig.config.load import RigConfig, load_config
from rig.config.schema import SensingSection
from rig.drivers.profiles import load_profile
from rig.control.records import TICK_FIELDS
from rig.sensing import SensingConfig, StateSensing, make_sensing, registry as sensing_registry
from rig.analysis.stats import steady_state
from rig.control.tuning import ScheduledChanges, logged_changes
from rig.session import schema as S
from rig.session.reader import Frame, Session, SessionError, load_session
from rig.startup import deferred_signals

# columns measured on the wall clock: a re-run cannot (and need not) reproduce them
WALL_CLOCK_COLUMNS = ("latency", "cpu")


def to_message(f: Frame) -> can.Message:
    return can.Message(timestamp=f.timestamp, arbitration_id=f.arbitration_id, is_extended_id=f.extended,
                       is_remote_frame=f.remote, is_error_frame=f.error, is_fd=f.fd, bitrate_switch=f.brs,
                       error_state_indicator=f.esi, dlc=f.dlc, data=f.data, is_rx=False, check=False)


def play(frames: Iterable[Frame], bus: can.BusABC, speed: float = 1.0, timeline: str = "bus",
         which: str = "all", progress: Callable[[int, float], None] | None = None) -> int:
    """Send ``frames`` in order, spaced as logged divided by ``speed`` (0: no waiting); returns the count.

    timeline "bus": the frames' bus timestamps (the real spacing on the bus); "session": the
    session timeline (for a lockstep session, simulated time, i.e. its true 1 kHz pace).
    """
    n = 0
    t_first: float | None = None
    start = 0.0
    clock, sleep = time.perf_counter, time.sleep
    for f in frames:
        if (which == "tx" and not f.tx) or (which == "rx" and f.tx):
            continue
        ts = f.timestamp if timeline == "bus" else f.log_time * 1e-9
        if speed > 0:
            if t_first is None:
                t_first, start = ts, clock()
            delay = start + (ts - t_first) / speed - clock()
            if delay > 1e-4:          # shorter waits overshoot; the absolute schedule catches up
                sleep(delay)
        bus.send(to_message(f))
        n += 1
        if progress is not None and n % 1000 == 0:
            progress(n, ts - (t_first or ts))
    return n


def session_config(session: Session, directory: Path) -> tuple[RigConfig, dict, dict]:
    """The RigConfig a session ran with, rebuilt from its config attachments and overrides:
    (config, command-line flag overrides by section, ``--set`` overrides by dotted path). The
    attachments are written to ``directory``, which must outlive the run of the config: a
    profile's files (cia402.yaml's EDS files) are read from it when the run starts."""
    d = Path(directory)
    for name in CONFIG_FILES:
        if f"configs/{name}" not in session.attachments:
            raise SessionError(f"{session.path}: no configs/{name} attachment")
    for key, data in session.attachments.items():      # the four, a profile's own file, its EDS files
        name = key.removeprefix("configs/")
        parts = name.split("/")
        if key.startswith("configs/") and name and all(p and not p.startswith(".") for p in parts):
            (d / name).parent.mkdir(parents=True, exist_ok=True)
            (d / name).write_bytes(data)
    settings = json.loads(session.meta.get("set", "{}"))
    logged = session.config if isinstance(session.config, dict) else {}
    source = logged.get("plant_source")
    if isinstance(source, dict) and isinstance(source.get("text"), str):
        # the identified plant the model used, as recorded (its file may be anywhere, or gone)
        copy = d / ".plant_source" / "plant.yaml"
        copy.parent.mkdir(parents=True, exist_ok=True)
        copy.write_text(source["text"], encoding="utf-8")
        if "plant.from" in settings:
            settings = {**settings, "plant.from": str(copy)}
        else:           # rig.yaml named it: point the attached rig.yaml at the copy (a profile reads it too)
            _point_rig_yaml_at(d / "rig.yaml", copy)
    cfg = load_config(d, overrides=settings or None)
    overrides = json.loads(session.meta.get("overrides", "{}"))
    cfg = cfg.replace(**overrides) if overrides else cfg
    as_recorded = getattr(load_profile(cfg.hardware), "as_recorded", None)
    if as_recorded is not None:        # what a key added since means for a file written without it
        cfg = dataclasses.replace(cfg, hardware_config=as_recorded(cfg.hardware_config))
    cfg = _polarity_as_recorded(cfg)
    if not _reproduces(_located(session.config), _located(json.loads(S.to_json(cfg.resolved())))):
        raise SessionError(f"{session.path}: its config attachments and overrides do not reproduce the "
                           f"logged resolved config")
    return cfg, overrides, settings


def _polarity_as_recorded(cfg: RigConfig) -> RigConfig:
    """Before rig.yaml's ``encoder.direction`` and sim.yaml's ``encoder_mounting`` (issue 24), the
    simulated CiA 406 encoder counted down as θ grew at the code-sequence bit's reset value and the
    rig negated its count by that bit. That run, frame for frame, is today's reversed mounting read
    with direction -1; the rig_nodes encoder has always counted up with θ (today's normal)."""
    if cfg.hardware != "cia402":
        return cfg
    rig_yaml = yaml.safe_load(cfg.files.get("rig.yaml", "")) or {}
    sim_yaml = yaml.safe_load(cfg.files.get("sim.yaml", "")) or {}
    if not isinstance(rig_yaml, dict) or not isinstance(sim_yaml, dict) or "encoder" in rig_yaml \
            or "encoder_mounting" in sim_yaml:
        return cfg
    return dataclasses.replace(cfg, encoder=dataclasses.replace(cfg.encoder, direction=-1),
                               sim=dataclasses.replace(cfg.sim, encoder_mounting="reversed"))


def _point_rig_yaml_at(rig_yaml: Path, plant_file: Path) -> None:
    """Rewrite rig.yaml's ``plant.from`` to ``plant_file`` (the rest of the file as it was)."""
    data = yaml.safe_load(rig_yaml.read_text(encoding="utf-8"))
    if isinstance(data, dict) and isinstance(data.get("plant"), dict) and "from" in data["plant"]:
        data["plant"]["from"] = str(plant_file)
        rig_yaml.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")


def _located(config: Any) -> Any:
    """A resolved config without where its identified plant's file was (the rerun reads the
    recorded copy: its hash and values must agree, not its path)."""
    src = config.get("plant_source") if isinstance(config, dict) else None
    if not isinstance(src, dict):
        return config
    return {**config, "plant_source": {k: v for k, v in src.items() if k not in ("written", "path")}}


def _reproduces(logged: object, now: object) -> bool:
    """Every logged value is what the attachments give now. Fields added since the session was
    written (absent from its log) take their defaults, since its files could not set them."""
    if isinstance(logged, dict) and isinstance(now, dict):
        return all(k in now and _reproduces(v, now[k]) for k, v in logged.items())
    return logged == now


@dataclass
class Comparison:
    ticks: int
    columns: list[str]
    frames: dict[str, int]                  # direction → frames compared
    differences: list[str]

    @property
    def identical(self) -> bool:
        return not self.differences


def compare_sessions(a: Session, b: Session) -> Comparison:
    """Bit-for-bit comparison of two sessions' tick states (not wall-clock columns) and frames.
    A torn or damaged ``a`` is compared as the prefix it is."""
    diffs: list[str] = []
    prefix = not a.complete
    if a.n != b.n and not (prefix and a.n <= b.n):
        diffs.append(f"ticks: {a.n} vs {b.n}")
    n = min(a.n, b.n)
    columns = [c for c in TICK_FIELDS if c not in WALL_CLOCK_COLUMNS]
    for col in columns:
        x, y = a.ticks[col][:n], b.ticks[col][:n]
        same = (x == y) | (np.isnan(x) & np.isnan(y)) if x.dtype.kind == "f" else x == y
        if not same.all():
            k = int(np.argmin(same))
            diffs.append(f"{col}: {int((~same).sum())} ticks differ, first at k={k} ({x[k]!r} vs {y[k]!r})")
    counted: dict[str, int] = {}
    if a.frames is not None and b.frames is not None:
        for label, tx in (("tx", True), ("rx", False)):
            fa = [(f.arbitration_id, f.data) for f in a.frames if f.tx is tx]
            fb = [(f.arbitration_id, f.data) for f in b.frames if f.tx is tx]
            if prefix:
                fb = fb[:len(fa)]
            counted[label] = min(len(fa), len(fb))
            if fa != fb:
                i = next((i for i, (p, q) in enumerate(zip(fa, fb)) if p != q), min(len(fa), len(fb)))
                diffs.append(f"{label} frames: {len(fa)} vs {len(fb)}, first difference at #{i}")
    return Comparison(ticks=n, columns=columns, frames=counted, differences=diffs)


def rerun(session: Session, out: Path | None = None, force: bool = False) -> tuple[Session, Comparison]:
    """Run a lockstep session's config again on the embedded simulator; compare with the original.
    ``out``: keep the re-run's file there (rig.output's rule: ``force`` replaces an existing file,
    never the session itself)."""
    from rig.commands.run import execute          # the same run path as `rig run`
    from rig.session.writer import SessionWriter
    if session.n == 0:
        raise SessionError(f"{session.path}: no tick rows to compare a re-run with ({session.state})")
    if session.clock != "sim" or session.meta.get("iface") != "embedded":
        raise SessionError(f"{session.path}: only lockstep sessions on the embedded simulated device are "
                           f"deterministic (this one: clock {session.clock}, iface {session.meta.get('iface')})")
    if session.frames is None:
        session = load_session(session.path, frames=True)
    with tempfile.TemporaryDirectory(prefix="rig-rerun-") as d:
        try:
            cfg, overrides, settings = session_config(session, Path(d) / "configs")
        except (KeyError, TypeError, ValueError) as exc:
            raise SessionError(f"{session.path}: its config does not load ({type(exc).__name__}: "
                               f"{str(exc)[:80]})") from None
        path = out if out is not None else Path(d) / "rerun.mcap"
        with deferred_signals():      # bound in the same statement: a Ctrl-C cannot leave it unclosed
            writer = SessionWriter(path, cfg, iface=None, overrides=overrides, settings=settings,
                                   argv=["rig", "replay", "--rerun"], force=force, inputs=(session.path,))
        changes = logged_changes(session.events)       # online tuning: the same changes at the same ticks
        try:
            execute(cfg, None, quiet=True, sink=writer, tuning=ScheduledChanges(changes) if changes else None)
        finally:
            writer.close()
        again = load_session(path, frames=True)
    return again, compare_sessions(session, again)


# -- offline sensing --

def loop_input(theta_raw: np.ndarray) -> np.ndarray:
    """The angle the loop fed its sensing stage: a missing sample (NaN) is replaced by the loop's
    own rule (:func:`rig.control.law.hold_prediction`)."""
    out = np.empty_like(theta_raw)
    prev = last = math.nan
    for k, x in enumerate(theta_raw.tolist()):
        if x != x:
            x = hold_prediction(last, prev)
        out[k] = x
        prev, last = last, x
    return out


def run_scheme(scheme: str, raw: np.ndarray, period: float, sensing_cfg: SensingConfig,
               reference: np.ndarray, command: np.ndarray, resolution: float,
               plant: PendulumParams, options: Any = None) -> np.ndarray:
    """Feed the scheme exactly what rig/control/loop.py fed it: the sample, the reference at the instant
    the loop used it and, for a model-based scheme, the command sent after each update."""
    s = make_sensing(scheme, period, sensing_cfg, resolution=resolution, plant=plant, options=options)
    observer = s if isinstance(s, StateSensing) else None
    out = np.empty_like(raw)
    if len(raw):
        s.reset(float(raw[0]), float(reference[0]))
    update = s.update
    for k, (x, r, v) in enumerate(zip(raw.tolist(), reference.tolist(), command.tolist())):
        out[k] = update(x, r)
        if observer is not None:
            observer.command(v)
    return out


@dataclass(frozen=True)
class SensingRow:
    scheme: str
    vs_true_pp: float | None        # % of the reference's peak-to-peak
    vs_true_rms: float | None       # rad
    vs_ref_pp: float | None
    vs_ref_rms: float | None
    reproduces_logged: bool | None  # the session's own scheme: equal to the logged sensed angle?


@dataclass(frozen=True)
class OfflineSensing:
    session: Session
    window: slice
    cycles: int
    offset: float                   # s after the sample at which the loop compared the sensed angle
    missing: int
    rows: list[SensingRow]


def offline_sensing(session: Session, schemes: Iterable[str] | None = None) -> OfflineSensing:
    """Each scheme on the session's logged encoder stream, against the angle at the instant the
    loop used it (t_k + T/2 for feedforward_at mid): the logged true angle (simulator only,
    linearly interpolated to that instant: error ≤ θ̈T²/8 ≈ 2e-6 rad) and the reference θ_d."""
    ctl = session.config["control"]
    T = session.period
    sc = ctl["sensing"]
    sensing_cfg = SensingSection(**sc).sensing_config()
    resolution = 2.0 * math.pi / int(session.config["can"]["encoder_counts_per_rev"])
    plant = PendulumParams(**session.config["plant"])
    traj = ctl["trajectory"]
    amp, freq = float(traj["amplitude"]), float(traj["frequency"])
    offset = 0.5 * T if ctl["controller"]["feedforward_at"] == "mid" else 0.0
    tk = session.ticks["t"]
    raw = loop_input(session.ticks["theta_raw"])
    ss = steady_state(session.ticks, float(ctl["loop"]["settle_time"]), freq, T, amp)
    truth = session.ticks["theta_true"]
    frac = offset / T
    true_at = truth.copy()
    true_at[:-1] = truth[:-1] + frac * (truth[1:] - truth[:-1])
    if frac:
        true_at[-1] = math.nan
    ref_at = amp * np.sin(2.0 * math.pi * freq * (tk + offset))
    rows = []
    for scheme in (sensing_registry.names() if schemes is None else schemes):
        options = sc.get("options")               # keyed by scheme: each takes its own
        sensed = run_scheme(scheme, raw, T, sensing_cfg, ref_at, session.ticks["v_a"], resolution, plant,
                            options)
        st, sr = ss.stats(sensed - true_at), ss.stats(sensed - ref_at)
        same = None
        if scheme == session.scheme:
            logged = session.ticks["sensed"]
            same = bool(np.array_equal(sensed, logged, equal_nan=True))
        rows.append(SensingRow(scheme, st.pp_percent if st else None, st.rms if st else None,
                               sr.pp_percent if sr else None, sr.rms if sr else None, same))
    return OfflineSensing(session, ss.window, ss.cycles, offset, int(np.isnan(session.ticks["theta_raw"]).sum()), rows)
