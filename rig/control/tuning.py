"""Online tuning: parameter changes checked off the loop, applied by it at a tick boundary.

Three pieces, so that the 1 kHz loop does none of the checking:

* ``check_change`` (run in the session writer process, where the live server lives): a
  requested change is checked with the config's own rules (the section's ``validate()`` and
  ``cross_check``), the reference amplitude against ``safety.angle_limit``, and closed-loop
  stability on the config's own model, ``rig/analysis/margins.py``'s loop_model (every pole of
  the whole sampled loop inside the unit circle). Schemes without a model (edge, kalman):
  gain and cutoff changes are refused, since nothing can check them while a motor runs.
* ``TuningInbox`` (rig process): a reader thread blocks on the pipe from the writer process
  and queues what arrives; the loop tests one integer per tick (``next_tick``) and calls
  ``poll`` only when something is there, so a tick with nothing to apply allocates nothing.
  ``ScheduledChanges`` is the same interface fed from a logged session (``replay --rerun``).
* ``apply`` (rig process, loop thread, at a tick boundary): changes the control law's
  gains, feedback switch or reference, or retunes the sensing filters bumplessly; it
  returns (old, new) for the ``tune`` event that logs it.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import threading
from collections import deque
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, Iterable, Protocol

from rig.drivers.profiles.rig_nodes.protocol import CanLayout
from rig.plant import PendulumParams

from rig.analysis.stability import loop_stability_problem
from rig.config.load import amplitude_check, cross_check
from rig.config.schema import ControlFile
from rig.config_io.strict_yaml import ConfigError, revalidate
from rig.control.model import Trajectory
from rig.sensing import FilteredSensing, VelocityEstimator
from rig.sensing import registry as sensing_registry

GAINS = "controller.gains"
FEEDBACK = "controller.feedback"
FILTER_CUTOFF = "sensing.filter_cutoff_hz"
VELOCITY_CUTOFF = "sensing.velocity_cutoff_hz"
AMPLITUDE = "trajectory.amplitude"
FREQUENCY = "trajectory.frequency"
PARAMETERS = (GAINS, FEEDBACK, FILTER_CUTOFF, VELOCITY_CUTOFF, AMPLITUDE, FREQUENCY)
_STABILITY = (GAINS, FEEDBACK, FILTER_CUTOFF, VELOCITY_CUTOFF)   # changes that move the loop's poles

EVENT_APPLIED = "tune"             # logged by the loop: name, old, new
EVENT_REFUSED = "tune_refused"     # logged by the loop: name, value, reason
NEVER = sys.maxsize


class TuningError(ValueError):
    """A refused change; the message is the reason the client is shown."""


@dataclass(frozen=True)
class ParamChange:
    name: str
    value: Any                     # tuple[float, float] for gains, bool for feedback, else float
    ok: bool = True                # False: refused by check_change (logged, not applied)
    reason: str = ""


# -- the values, as the config holds them and as the protocol carries them --

def current_values(control: ControlFile) -> dict[str, Any]:
    c = control
    return {GAINS: tuple(c.controller.gains), FEEDBACK: c.controller.feedback,
            FILTER_CUTOFF: c.sensing.filter_cutoff_hz, VELOCITY_CUTOFF: c.sensing.velocity_cutoff_hz,
            AMPLITUDE: c.trajectory.amplitude, FREQUENCY: c.trajectory.frequency}


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TuningError(f"{name}: must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise TuningError(f"{name}: must be a finite number")
    return x


def coerce(name: str, value: Any) -> Any:
    """The protocol's value (JSON: ints for whole floats, lists for tuples) as the config's type."""
    if name not in PARAMETERS:
        raise TuningError(f"{name}: not a tunable parameter (tunable: {', '.join(PARAMETERS)})")
    if name == GAINS:
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            raise TuningError(f"{name}: must be two numbers [K1 V/rad, K2 V·s/rad], got {value!r}")
        return (_number(name, value[0]), _number(name, value[1]))
    if name == FEEDBACK:
        if not isinstance(value, bool):
            raise TuningError(f"{name}: must be true or false, got {value!r}")
        return value
    return _number(name, value)


# -- checking (writer process) --

def check_change(control: ControlFile, plant: PendulumParams, layout: CanLayout, name: str,
                 value: Any, resolution: float | None = None) -> tuple[ControlFile, Any]:
    """The control config with ``name`` set to ``value``, and the coerced value; raises
    TuningError with the reason when the config's rules or the loop's stability refuse it: the
    rules of a load (declared ranges, cross_check, amplitude_check) and the start-up stability check
    (rig.analysis.stability), with the encoder ``resolution`` of the run's profile (default: the layout's)."""
    value = coerce(name, value)
    section, field = name.split(".")
    scheme = control.sensing.scheme
    uses = sensing_registry.get(scheme).uses
    if name == FILTER_CUTOFF and not uses("filter_cutoff_hz"):
        raise TuningError(f"{name}: sensing scheme {scheme} has no low-pass (only the +filter schemes)")
    if name == VELOCITY_CUTOFF and not uses("velocity_cutoff_hz"):
        raise TuningError(f"{name}: sensing scheme {scheme} estimates the velocity itself")
    try:
        new_section = revalidate(getattr(control, section), "", section, **{field: value})
    except ValueError as exc:
        raise TuningError(f"{exc.field}: {exc.problem}" if isinstance(exc, ConfigError) else str(exc)) from None
    new = dataclasses.replace(control, **{section: new_section})
    problem = cross_check(new, layout) or amplitude_check(new)
    if not problem and name in _STABILITY:
        problem = loop_stability_problem(new, plant, layout.rad_per_count if resolution is None else resolution)
        if problem:
            problem = (name, problem[1])
    if problem:
        raise TuningError(f"{problem[0]}: {problem[1]}")
    return new, value


# -- the loop side --

@dataclass(frozen=True)
class ShiftedTrajectory(Trajectory):
    """θ_d = A sin(2πf (t − t0) + φ0): a reference whose frequency was changed at t0 without a
    jump in phase (a plain A sin(2πf t) would jump by 2πΔf·t0)."""

    t0: float = 0.0
    phase: float = 0.0

    def at(self, t: float) -> tuple[float, float, float]:
        w = 2.0 * math.pi * self.frequency
        x = w * (t - self.t0) + self.phase
        s, c = math.sin(x), math.cos(x)
        a = self.amplitude
        return a * s, a * w * c, -a * w * w * s


def retuned(traj: Trajectory, t: float, amplitude: float | None = None,
            frequency: float | None = None) -> ShiftedTrajectory:
    """``traj`` from time ``t`` on with a new amplitude or frequency, phase-continuous at ``t``."""
    t0, phase = (traj.t0, traj.phase) if isinstance(traj, ShiftedTrajectory) else (0.0, 0.0)
    here = 2.0 * math.pi * traj.frequency * (t - t0) + phase
    return ShiftedTrajectory(amplitude=traj.amplitude if amplitude is None else amplitude,
                             frequency=traj.frequency if frequency is None else frequency,
                             t0=t, phase=math.fmod(here, 2.0 * math.pi))


@dataclass
class TunableLaw:
    """The tunable part of the control law: V_a = V_d(θ_d) + K·e, K = 0 with feedback off."""

    gains: tuple[float, float]
    feedback: bool
    trajectory: Trajectory

    @property
    def k(self) -> tuple[float, float]:
        return self.gains if self.feedback else (0.0, 0.0)


class Retunable(Protocol):
    gains: tuple[float, float]
    feedback: bool
    trajectory: Trajectory


def apply(change: ParamChange, law: Retunable, sensing: object, velocity: VelocityEstimator,
          t: float) -> tuple[Any, Any]:
    """Apply an accepted change at the tick boundary of time ``t``; returns (old, new)."""
    name, value = change.name, change.value
    if name == GAINS:
        old, law.gains = law.gains, tuple(value)
    elif name == FEEDBACK:
        old, law.feedback = law.feedback, bool(value)
    elif name in (AMPLITUDE, FREQUENCY):
        traj = law.trajectory
        old = traj.amplitude if name == AMPLITUDE else traj.frequency
        law.trajectory = retuned(traj, t, **{name.split(".")[1]: value})
    elif name == FILTER_CUTOFF:
        if not isinstance(sensing, FilteredSensing):
            raise TuningError(f"{name}: this sensing stage has no low-pass")
        old = sensing.lowpass.cutoff_hz
        sensing.lowpass.retune(value)
    elif name == VELOCITY_CUTOFF:
        old = velocity.cutoff_hz
        velocity.retune(value)
    else:
        raise TuningError(f"{name}: not a tunable parameter")
    return old, value


class TuningInbox:
    """Changes from the writer process, for the loop to take at its next tick boundary.

    A daemon thread blocks on the pipe (no cost until a change arrives) and queues each
    ParamChange; ``next_tick`` drops to 0 when one is queued, so the loop's test
    ``k >= inbox.next_tick`` is one integer compare per tick.
    """

    def __init__(self, conn: Connection) -> None:
        self._conn = conn
        self._queue: deque[ParamChange] = deque()
        self.next_tick = NEVER
        self._thread = threading.Thread(target=self._read, name="tuning-inbox", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while True:
            try:
                change = self._conn.recv()
            except (EOFError, OSError):
                return
            if isinstance(change, ParamChange):
                self._queue.append(change)
                self.next_tick = 0

    def poll(self, k: int = 0) -> list[ParamChange]:
        """What arrived so far, oldest first (non-blocking)."""
        self.next_tick = NEVER           # before draining: a change queued meanwhile re-arms it
        q = self._queue
        return [q.popleft() for _ in range(len(q))]

    def close(self) -> None:
        """After the writer process ended (its end closed, so the reader saw EOF)."""
        self._thread.join(1.0)
        try:
            self._conn.close()
        except OSError:
            pass


class ScheduledChanges:
    """The same interface, fed from a session's logged ``tune``/``tune_refused`` events: each
    comes out at the tick it was logged at (``replay --rerun``)."""

    def __init__(self, changes: Iterable[tuple[int, ParamChange]]) -> None:
        self._items = sorted(changes, key=lambda kc: kc[0])   # stable: same-tick order kept
        self._i = 0
        self.next_tick = self._items[0][0] if self._items else NEVER

    def poll(self, k: int = 0) -> list[ParamChange]:
        out = []
        items, i = self._items, self._i
        while i < len(items) and items[i][0] <= k:
            out.append(items[i][1])
            i += 1
        self._i = i
        self.next_tick = items[i][0] if i < len(items) else NEVER
        return out

    def close(self) -> None:
        pass


def logged_changes(events: Iterable[dict[str, Any]]) -> list[tuple[int, ParamChange]]:
    """(tick, change) of a session's tuning events, in log order."""
    out = []
    for ev in events:
        data = ev.get("data", {})
        if ev.get("kind") == EVENT_APPLIED:
            out.append((int(data["tick"]), ParamChange(data["name"], coerce(data["name"], data["new"]))))
        elif ev.get("kind") == EVENT_REFUSED:
            out.append((int(data["tick"]), ParamChange(data["name"], data.get("value"), ok=False,
                                                       reason=str(data.get("reason", "")))))
    return out


def _show(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(f"{v:g}" for v in value) + "]"
    if isinstance(value, bool):
        return "on" if value else "off"
    return f"{value:g}" if isinstance(value, (int, float)) else repr(value)


def summary_lines(events: Iterable[tuple[float, str, dict]]) -> list[str]:
    """The summary's lines about online tuning (none when nothing was tuned)."""
    applied = [(t, d) for t, kind, d in events if kind == EVENT_APPLIED]
    refused = [(t, d) for t, kind, d in events if kind == EVENT_REFUSED]
    if not applied and not refused:
        return []
    lines = [f"online tuning: {len(applied)} change(s) applied, {len(refused)} refused "
             f"(steady-state figures above use the initial config)"]
    for t, d in applied:
        lines.append(f"  t = {t:.3f} s (tick {d['tick']}): {d['name']} {_show(d['old'])} → {_show(d['new'])}")
    for t, d in refused:
        lines.append(f"  t = {t:.3f} s (tick {d['tick']}): refused {d['name']} = {_show(d.get('value'))}: "
                     f"{d.get('reason', '')}")
    return lines
