"""The 1 kHz loop (paper Fig. 5, eq. 9–10) as ros2_control's manager runs it: read → update → write.

Each tick: the hardware component samples (``read``: SYNC and the encoder's answer), the
control law turns the angle into a command (``update``), the component sends it (``write``),
the recorder stores the row. Between ticks the component handles what else arrived (status,
truth, heartbeats, EMCY), and the safety checks judge it. The loop sees only these
interfaces: no COB-ID, NMT, heartbeat or frame bytes (those are the profile's, under
``rig.drivers.profiles``). Every stop — safety check, reported fault, bus error, signal —
ends with the component's safe stop sequence (docs/faults.md lists them with their tests).
"""
from __future__ import annotations

import gc
import time
from dataclasses import dataclass, field
from typing import Any

import can

from rig.drivers.bus import bus_error_text
from rig.drivers.system import DriveStatus, FrameStats, HardwareFault, SystemInterface, SystemTiming

from rig.config.load import RigConfig
from rig.control.direction import DirectionCheck, DirectionResult
from rig.control.law import ControlLaw
from rig.control.hardware import make_system
from rig.control.pacing import LockstepPacer, RealTimePacer
from rig.control.records import TickRecords
from rig.control.recorder import Recorder
from rig.control.safety import EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK, SafetyChecks, StopRun
from rig.control.sink import NullSink, SessionSink, tapped
from rig.analysis.stats import overrun as deadline_overrun
from rig.control.tuning import EVENT_APPLIED, EVENT_REFUSED, TunableLaw, apply as apply_change

__all__ = ["ControlLoop", "RunResult", "Counters", "StopRun", "EXIT_OK", "EXIT_FAULT", "EXIT_INTERRUPTED"]


@dataclass
class Counters(FrameStats):
    ticks: int = 0
    missed_samples: int = 0        # ticks with no valid encoder answer in time
    missed_in_row: int = 0
    missed_deadlines: int = 0      # overruns: ticks whose command went out after the next tick's deadline
    max_overrun: float = 0.0       # s past the deadline, the largest overrun
    voltage_clamped: int = 0


@dataclass
class RunResult:
    records: TickRecords
    counters: Counters
    reason: str
    exit_code: int
    scheme: str
    clock: str
    period: float
    wall_time: float
    events: list[tuple[float, str, dict]] = field(default_factory=list)
    shutdown: str = ""             # how the stop sequence went (drive disabled, NMT stop sent / failed)
    shutdown_ok: bool = True
    realtime: str = ""             # what the OS granted for the run (rig.control.realtime), if set up
    hardware: dict[str, Any] = field(default_factory=dict)   # what the profile found at bring-up
    sync_stamps: Any = None        # kernel SYNC: each tick's SYNC kernel receive time (s), else None
    direction_check: dict[str, Any] | None = None   # the bring-up direction check's result, if it ran


class _Observer:
    """Routes the hardware's asynchronous reports to the recorder and the safety checks."""

    def __init__(self, recorder: Recorder) -> None:
        self.v_applied = recorder.views["v_applied"]     # memoryview: a cheap store per status
        self.on_truth = recorder.views["theta_true"].__setitem__   # on_truth(tick, angle): one C call
        self.on_event = recorder.event

    def on_drive_status(self, status: DriveStatus) -> None:
        """Records the applied value only; ControlLoop replaces it by SafetyChecks.drive, which
        records it and judges the status, in one call per status."""
        if status.tick >= 0:
            self.v_applied[status.tick] = status.applied


class ControlLoop:
    """Orchestration of one run: lifecycle, pacing, read → update → write, the stop."""

    def __init__(self, cfg: RigConfig, bus: can.BusABC, sink: SessionSink | None = None,
                 tuning: object | None = None, law: ControlLaw | None = None, external_bus: bool = False) -> None:
        """``external_bus``: ``bus`` is not the embedded simulated device's (rig.runner.is_external):
        its devices count wall time, so the profile sends the master heartbeat on wall time."""
        self.cfg = cfg
        self.tuning = tuning             # rig.control.tuning.TuningInbox / ScheduledChanges, or None: no online tuning
        c = cfg.control
        self.sink = sink or NullSink()
        # without a sink, skip the tap: one call less per frame on the 1 kHz path
        bus = bus if isinstance(self.sink, NullSink) else tapped(bus, self.sink)
        self.period = c.loop.period
        self.n_ticks = int(round(c.loop.duration / self.period))
        self.counters = Counters()
        self.recorder = Recorder(self.n_ticks, self.period, self.sink)
        self.records = self.recorder.records
        self.events = self.recorder.events
        # another law with ControlLaw's interface: `rig identify`'s open-loop excitation
        self.law = law if law is not None else ControlLaw(cfg)
        self._tunable = TunableLaw(cfg.control.controller.gains, cfg.control.controller.feedback,
                                   cfg.control.trajectory) if tuning is not None else None
        self.scheme = self.law.scheme
        lockstep = c.loop.clock == "sim"
        timing = SystemTiming(period=self.period, lockstep=lockstep,
                              answer_timeout=c.loop.lockstep_timeout if lockstep else c.loop.encoder_timeout,
                              startup_timeout=c.loop.startup_timeout,
                              kernel_sync=c.loop.sync_source == "kernel", n_ticks=self.n_ticks,
                              wall_heartbeat=external_bus)
        observer = _Observer(self.recorder)
        self.system: SystemInterface = make_system(cfg, bus, timing, observer, self.counters)
        self.safety = SafetyChecks(cfg, self.counters, self.recorder.v_a, self.system.command_unit,
                                   self.recorder.lateness, self.recorder.latency,
                                   applied=observer.v_applied)
        observer.on_drive_status = self.safety.drive     # records v_applied and checks: one call per status
        self.system.check_abort = self._raise_pending
        # kernel SYNC: the system's read waits for the SYNC the kernel sends; no schedule of our own
        self.kernel_sync = timing.kernel_sync
        self.pacer = LockstepPacer(self.period) if lockstep or self.kernel_sync else \
            RealTimePacer(self.period, c.loop.spin_us)
        self.direction: DirectionResult | None = None   # the bring-up direction check's, if it ran
        self.k = 0                       # current tick, read by the status thread
        self.last_error = float("nan")   # read by the status thread

    def event(self, kind: str, **data: object) -> None:
        self.recorder.event(kind, **data)

    def request_stop(self, reason: str, exit_code: int = EXIT_INTERRUPTED) -> None:
        """Stop at the next tick boundary (safe from a signal handler: it only sets a flag)."""
        self.safety.stop(reason, exit_code)

    def _raise_pending(self) -> None:
        if self.system.fault is not None:
            self.safety.stop(self.system.fault.reason, self.system.fault.exit_code)
        if self.safety.pending is not None:
            raise self.safety.pending

    def run(self, direction_only: bool = False) -> RunResult:
        """The run: bring-up, the direction check (if on), the loop, the stop. ``direction_only``:
        bring-up, the direction check (whatever control.yaml's enabled says) and the stop, no loop
        (`rig probe --direction`)."""
        c = self.cfg.control
        wall0 = time.perf_counter()
        reason, code = "completed", EXIT_OK
        try:
            self.system.configure()
            self.system.activate()
            if c.direction_check.enabled or direction_only:
                self.direction_check()
            if direction_only:
                raise StopRun("direction check only", EXIT_OK)
            self.event("start", scheme=self.scheme, clock=c.loop.clock)
            # no garbage collection inside the loop: a collection of what earlier work left (another
            # run's cycles) costs milliseconds at a random tick; the loop itself makes no cycles
            gc_was_enabled = gc.isenabled()
            gc.disable()
            try:
                self._loop()
            finally:
                if gc_was_enabled:
                    gc.enable()
        except StopRun as stop:
            reason, code = stop.reason, stop.exit_code
        except HardwareFault as fault:
            reason, code = fault.reason, fault.exit_code
        except KeyboardInterrupt:
            reason, code = "interrupted (Ctrl-C)", EXIT_INTERRUPTED
        except (can.CanError, OSError) as exc:
            reason, code = f"CAN bus error: {bus_error_text(exc)}", EXIT_FAULT
        except BaseException:
            # a bug: make the hardware safe first, then let it surface with its traceback
            self.records.n = self.counters.ticks
            self.system.deactivate()
            raise
        self.records.n = self.counters.ticks
        ok, shutdown = self.system.deactivate()
        if not ok:
            self.event("stop_failed", error=shutdown)
        self.event("stop", reason=reason, shutdown=shutdown)
        stamps = getattr(self.system, "sync_stamps", None)
        return RunResult(self.records, self.counters, reason, code, self.scheme, c.loop.clock, self.period,
                         time.perf_counter() - wall0, self.events, shutdown, ok,
                         hardware=self.system.describe(),
                         sync_stamps=None if stamps is None else stamps[:self.counters.ticks],
                         direction_check=None if self.direction is None else self.direction.describe())

    def direction_check(self) -> DirectionResult:
        """The bring-up direction check (rig.control.direction) on the activated system; raises
        StopRun on a refusal (the caller's stop path shuts the drive down). Its result is kept for
        the run's result and session either way."""
        check = DirectionCheck(self.cfg, self.system, self.counters, self.event)
        self.direction = check.result
        return check.run()

    def _loop(self) -> None:
        T = self.period
        lockstep = self.cfg.control.loop.clock == "sim"
        rec, law, safety, system, pacer = self.recorder, self.law, self.safety, self.system, self.pacer
        counters, sink = self.counters, self.sink
        # memoryviews of the record columns: the same buffers, stored into ~6x cheaper than numpy items
        v = rec.views
        col_t, col_thd, col_raw, col_sensed, col_vel, col_err = (
            v["t"], v["theta_d"], v["theta_raw"], v["sensed"], v["velocity"], v["error"])
        col_vd, col_va, col_late, col_lat, col_missed, col_cpu = (
            v["v_d"], v["v_a"], v["lateness"], v["latency"], v["missed"], v["cpu"])
        alim = safety.angle_limit
        model_based = law.observer is not None
        kernel_sync = self.kernel_sync
        clock = time.perf_counter
        tick = None if isinstance(sink, NullSink) else sink.tick
        wait = pacer.wait
        tuning = self.tuning
        # the per-tick calls as locals: a call through an attribute that the instance holds (write,
        # read) is never specialised by CPython 3.11, and each local saves the method lookup
        poll, read, write = system.poll, system.read, system.write
        reference, update, commanded = law.reference, law.update, law.commanded
        pacer.start()
        for k in range(self.n_ticks):
            self.k = rec.k = k
            poll()                            # the previous tick's status, truth, heartbeats first
            if k > safety.status_deadline or system.fault is not None or safety.pending is not None:
                safety.drive_silent(k)
                self._raise_pending()
            if tuning is not None and k >= tuning.next_tick:   # online tuning, in the slack before SYNC
                self._retune(tuning.poll(k), k * T)
            lateness = wait(k)
            t_sync = clock()
            sample = read(k)                  # read: SYNC k and its encoder answer
            t_sample = clock()
            if kernel_sync:                   # tick start = the kernel SYNC's reception
                lateness, t_sync = sample.sync_lateness, sample.sync_clock
            th_d = reference(k)
            try:
                if sample.valid:              # safety.sample's first case, inline (nearly every tick)
                    counters.missed_in_row = 0
                    ok = True
                else:
                    ok = safety.sample(k, sample)
            except StopRun:
                counters.ticks = k + 1
                rec.stop_row(k, th_d)         # the row of the stop has its time
                raise
            if ok:
                raw = sample.angle
            else:
                col_missed[k] = 1
                raw = law.hold()              # hold the course: extrapolate the last two samples
                sink.event(k * T, "encoder_missing", tick=k)
            if abs(raw) > alim:
                counters.ticks = k + 1
                rec.stop_row(k, th_d, raw)
                safety.angle(raw)
            v_a = update(k, raw)              # update: sensing, eq. 9 + eq. 10, clamp
            if law.clamped:
                counters.voltage_clamped += 1
            t_built = clock()
            write(v_a)                        # write: the command, held over [kT, (k+1)T]
            if model_based:
                commanded(v_a)
            t_cmd = clock()
            latency = t_cmd - t_sync
            col_t[k] = k * T
            col_thd[k] = th_d
            if sample.received:
                col_raw[k] = raw
            col_sensed[k] = law.sensed
            col_vel[k] = law.velocity
            err = law.error
            col_err[k] = err
            col_vd[k] = law.v_d
            col_va[k] = v_a
            col_late[k] = lateness
            col_lat[k] = latency
            self.last_error = err
            counters.ticks = k + 1
            if tick is not None:
                tick(k)
            col_cpu[k] = (t_built - t_sample) + (clock() - t_cmd)
            if not lockstep:
                over = deadline_overrun(lateness, latency, T)
                if over > 0.0:
                    self.event("overrun", tick=k, overrun_us=round(over * 1e6, 1))
                    safety.overrun(k, over)
        system.finish()                       # the last tick's truth/status frames
        self._raise_pending()

    def _retune(self, changes: list, t: float) -> None:
        """Apply (or log the refusal of) the parameter changes that arrived, at this tick boundary."""
        law, tl = self.law, self._tunable
        for ch in changes:
            if not ch.ok:
                self.event(EVENT_REFUSED, tick=self.k, name=ch.name, value=ch.value, reason=ch.reason)
                continue
            old, new = apply_change(ch, tl, law.sensing, law.velocity_estimator, t)
            self.event(EVENT_APPLIED, tick=self.k, name=ch.name, old=old, new=new)
        law.gains, law.trajectory = tl.k, tl.trajectory
