"""The 1 kHz feed-forward + state-feedback loop over CAN (paper Fig. 5, eq. 9–10).

Each tick: SYNC → wait for the encoder's answer → sensing stage → θ_d, V_d, e → command
V_a = V_d + K·e to the amplifier. The loop knows drivers and control, never frame bytes.
Everything per tick is stored into preallocated arrays; logging goes to a sink that only
enqueues. Safety: voltage clamp, angle limit, encoder-loss limit, amplifier faults, bus-off
and bus errors, overrun budget, stop requests (SIGINT/SIGTERM), Ctrl-C — each ends the run
with the amplifier disabled and NMT stop sent (docs/faults.md lists them with their tests).
"""
from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import can

from rig.drivers.amplifier import AmplifierDriver
from rig.drivers.bus import bus_error_text
from rig.drivers.can_errors import decode_message
from rig.drivers.encoder import EncoderDriver
from rig.drivers.master import Master
from rig.drivers.protocol import (EMCY_NO_ERROR, NMT_RESET_COMM, NMT_START, NMT_STOP, STATE_BOOTUP,
                              STATE_OPERATIONAL, STATE_STOPPED, emcy_text)

from .config import RigConfig
from .model import feedforward
from .pacing import LockstepPacer, RealTimePacer
from .records import TickRecords
from .sensing import StateSensing, VelocityEstimator, make_sensing
from .sink import NullSink, SessionSink, TappedBus
from .tuning import EVENT_APPLIED, EVENT_REFUSED, TunableLaw, apply as apply_change

EXIT_OK, EXIT_FAULT, EXIT_INTERRUPTED = 0, 1, 130
DISABLE_ATTEMPTS, DISABLE_RETRY_S = 3, 0.005   # the amplifier-off command is retried on a bus error
CAN_ERROR_EVENTS_PER_KIND = 20   # log this many error-frame events per kind, count the rest


class StopRun(Exception):
    """Raised inside the loop to end a run safely with a reason."""

    def __init__(self, reason: str, exit_code: int = EXIT_FAULT) -> None:
        super().__init__(reason)
        self.reason, self.exit_code = reason, exit_code


@dataclass
class Counters:
    ticks: int = 0
    missed_samples: int = 0        # ticks with no encoder answer in time
    stale_samples: int = 0         # encoder answers to an earlier SYNC
    missed_in_row: int = 0
    missed_deadlines: int = 0      # overruns: ticks whose command went out after the next tick's deadline
    max_overrun: float = 0.0       # s past the deadline, the largest overrun
    unknown_frames: int = 0        # frames the rig has no use for (unknown id, extended id, remote)
    malformed_frames: int = 0      # known id, wrong length
    error_frames: int = 0          # CAN error frames reported by the interface
    malformed_by_frame: dict[str, int] = field(default_factory=dict)   # frame name → count
    unknown_by_kind: dict[str, int] = field(default_factory=dict)      # "id 0x123", "error frame 0x040"... → count
    voltage_clamped: int = 0
    frames_rx: int = 0
    frames_tx: int = 0
    error_frames: int = 0          # SocketCAN error frames (controller/bus trouble)
    can_errors: dict[str, int] = field(default_factory=dict)   # error-frame kind → count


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
    shutdown: str = ""             # how the stop sequence went (amplifier disabled, NMT stop sent / failed)
    shutdown_ok: bool = True
    realtime: str = ""          # what the OS granted for the run (rig.realtime), if set up


class ControlLoop:
    def __init__(self, cfg: RigConfig, bus: can.BusABC, sink: SessionSink | None = None,
                 tuning: object | None = None) -> None:
        self.cfg = cfg
        self.tuning = tuning             # rig.tuning.TuningInbox / ScheduledChanges, or None: no online tuning
        c = cfg.control
        self.sink = sink or NullSink()
        # without a sink, skip the tap: one call less per frame on the 1 kHz path
        self.bus = bus if isinstance(self.sink, NullSink) else TappedBus(bus, self.sink)
        self.layout = cfg.layout
        self.encoder = EncoderDriver(cfg.layout)
        self.amp = AmplifierDriver(cfg.layout, self.bus)
        self.master = Master(cfg.layout, self.bus)
        self.period = c.loop.period
        self.n_ticks = int(round(c.loop.duration / self.period))
        self.records = TickRecords(self.n_ticks)
        self.counters = Counters()
        self.events: list[tuple[float, str, dict]] = []
        self.scheme = c.sensing.scheme
        self.sensing = make_sensing(self.scheme, self.period, c.sensing.sensing_config(),
                                    resolution=cfg.layout.rad_per_count, plant=cfg.plant)
        self.velocity = VelocityEstimator(self.period, c.sensing.velocity_config())
        self.pacer = RealTimePacer(self.period, c.loop.spin_us) if c.loop.clock == "real" \
            else LockstepPacer(self.period)
        self.k = 0                       # current tick, read by the status thread
        self.last_error = math.nan       # read by the status thread
        self._truth = cfg.layout.sim_truth
        self._truth_tick = -1            # tick of the encoder answer the next sim_truth frame belongs to
        self._status_tick = -1           # tick of the SYNC the next amplifier status answers
        self._status_seen = -1            # tick of the last amplifier status received
        lay = cfg.layout
        # id → (frame name, DLC, handler) for everything but the encoder position
        self._dispatch = {lay.codecs[name].cob_id: (name, lay.codecs[name].dlc, handler) for name, handler in (
            ("amplifier_status", self._on_amp_status),
            ("amplifier_emcy", functools.partial(self._on_emcy, "amplifier")),
            ("encoder_emcy", functools.partial(self._on_emcy, "encoder")),
            ("amplifier_heartbeat", self.amp.handle_heartbeat),
            ("encoder_heartbeat", self.encoder.handle_heartbeat),
            ("sim_truth", self._on_truth),
        )}
        self._fault: StopRun | None = None   # set by handlers or request_stop(); raised at the next tick

    # -- frame handlers (everything but the encoder position) --
    def _on_amp_status(self, data: bytes, ts: float) -> None:
        s = self.amp.handle_status(data, ts)
        if s is None:
            return
        if self._status_tick >= 0:
            self.records.columns["v_applied"][self._status_tick] = s.voltage
        self._status_seen = self._status_tick
        if s.fault and self._fault is None:
            self._fault = StopRun(f"amplifier reports fault (statusword 0x{s.statusword:04X}, "
                                  f"last EMCY: {emcy_text(self.amp.emcy_code) if self.amp.emcy_code else 'none'})")

    def _on_emcy(self, node: str, data: bytes, ts: float) -> None:
        code = (self.amp if node == "amplifier" else self.encoder).handle_emcy(data, ts)
        if code is None:
            return
        self.event("emcy", node=node, code=code, text=emcy_text(code))
        if code != EMCY_NO_ERROR and self._fault is None:
            self._fault = StopRun(f"{node} EMCY 0x{code:04X}: {emcy_text(code)}")

    def _on_truth(self, data: bytes, ts: float) -> None:
        # the simulator sends its truth right after the encoder answer it belongs to
        tick, self._truth_tick = self._truth_tick, -1
        if tick >= 0:
            self.records.columns["theta_true"][tick] = self._truth.unpack(data)[0]

    def event(self, kind: str, **data: object) -> None:
        t = self.k * self.period
        self.events.append((t, kind, data))
        self.sink.event(t, kind, **data)

    def request_stop(self, reason: str, exit_code: int = EXIT_INTERRUPTED) -> None:
        """Stop at the next tick boundary (safe from a signal handler: it only sets a flag)."""
        if self._fault is None:
            self._fault = StopRun(reason, exit_code)

    def _handle_other(self, msg: can.Message) -> None:
        entry = self._dispatch.get(msg.arbitration_id)
        if entry is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self._odd_frame(msg)
            return
        name, dlc, handler = entry
        if len(msg.data) != dlc:
            self._malformed(name)
            return
        handler(msg.data, msg.timestamp)

    def _late_encoder(self, msg: can.Message) -> None:
        """An encoder frame outside its tick's wait: an answer to an earlier SYNC."""
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self._odd_frame(msg)
        elif len(msg.data) != self.layout.encoder_position.dlc:
            self._malformed("encoder_position")
        else:
            self.counters.stale_samples += 1
            self._truth_tick = -1

    # -- bad frames: counted per kind, the first of each kind logged; never fatal but bus-off --
    def _tally(self, by_kind: dict[str, int], kind: str, event: str) -> None:
        """Count one bad frame of ``kind``; the first of each kind is also logged as ``event``."""
        n = by_kind.get(kind, 0) + 1
        by_kind[kind] = n
        if n == 1:
            self.event(event, frame=kind)

    def _malformed(self, name: str) -> None:
        self.counters.malformed_frames += 1
        self._tally(self.counters.malformed_by_frame, name, "malformed_frame")

    def _odd_frame(self, msg: can.Message) -> None:
        cob = msg.arbitration_id
        if msg.is_error_frame:
            self._error_frame(msg)
            return
        if msg.is_remote_frame:
            kind = f"remote frame 0x{cob:03X}"
        elif msg.is_extended_id:
            kind = f"extended id 0x{cob:08X}"
        else:
            kind = f"id 0x{cob:03X}"
        self.counters.unknown_frames += 1
        self._tally(self.counters.unknown_by_kind, kind, "unknown_frame")

    def _error_frame(self, msg: can.Message) -> None:
        """A SocketCAN error frame: counted by kind, the first few of each kind logged; bus-off
        is a stop, since nothing gets through any more."""
        ev = decode_message(msg)
        counts = self.counters.can_errors
        self.counters.error_frames += 1
        first = any(counts.get(kind, 0) < CAN_ERROR_EVENTS_PER_KIND for kind in ev.kinds)
        for kind in ev.kinds:
            counts[kind] = counts.get(kind, 0) + 1
        if first:
            self.event("can_error", kinds=list(ev.kinds), text=ev.text, severity=ev.severity)
        if ev.severity == "fatal" and self._fault is None:
            self._fault = StopRun(f"CAN controller error: {ev.text}")

    # -- the run --
    def _await_boot(self) -> None:
        """NMT reset communication, then wait for both nodes' boot-up messages.

        A CANopen node answers the reset with a boot-up heartbeat; one that powers up while
        the rig listens sends it too. Either way the node is then listening, so the NMT
        start, the enable and the first SYNC that follow reach it (another process, a
        slow machine or the lab rig), and a missing node is a clear stop, not lost samples.
        """
        lay = self.layout
        pending = {lay.encoder_heartbeat.cob_id: ("encoder", lay.nodes.encoder),
                   lay.amplifier_heartbeat.cob_id: ("amplifier", lay.nodes.amplifier)}
        timeout = self.cfg.control.loop.startup_timeout
        self.master.nmt(NMT_RESET_COMM, 0)
        deadline = time.perf_counter() + timeout
        while pending:
            remaining = deadline - time.perf_counter()
            msg = self.bus.recv(remaining) if remaining > 0.0 else None
            if msg is None:
                missing = ", ".join(f"{name} (node 0x{node:02X})" for name, node in pending.values())
                raise StopRun(f"no boot-up from {missing} within loop.startup_timeout {timeout:g} s "
                              f"of NMT reset communication: is the device (sim-device) on this bus?")
            boot_up = msg.arbitration_id in pending and not msg.is_error_frame and \
                len(msg.data) >= 1 and msg.data[0] == STATE_BOOTUP
            if boot_up:
                name, node = pending.pop(msg.arbitration_id)
                self.event("boot_up", node=name)
            self._handle_other(msg)

    def _start_devices(self) -> None:
        self._await_boot()
        self.master.heartbeat(STATE_OPERATIONAL)
        self.master.nmt(NMT_START, 0)
        self.amp.enable(0.0)
        self.event("start", scheme=self.scheme, clock=self.cfg.control.loop.clock)

    def _stop_devices(self) -> tuple[bool, str]:
        """Amplifier off, NMT stop, stopped heartbeat; each step tried even if one before failed."""
        failed = []
        for attempt in range(DISABLE_ATTEMPTS):
            try:
                self.amp.disable()
                break
            except (can.CanError, OSError) as exc:
                if attempt + 1 == DISABLE_ATTEMPTS:
                    failed.append(f"amplifier disable not sent ({bus_error_text(exc)})")
                else:
                    time.sleep(DISABLE_RETRY_S)
        for what, send in (("NMT stop", lambda: self.master.nmt(NMT_STOP, 0)),
                           ("stopped heartbeat", lambda: self.master.heartbeat(STATE_STOPPED))):
            try:
                send()
            except (can.CanError, OSError) as exc:
                failed.append(f"{what} not sent ({bus_error_text(exc)})")
        if failed:
            text = "FAILED: " + "; ".join(failed) + " — the amplifier's master watchdog must cut the output"
            self.event("stop_failed", error=text)
            return False, text
        return True, "amplifier disabled (0 V, controlword shutdown), NMT stop sent"

    def run(self) -> RunResult:
        c = self.cfg.control
        wall0 = time.perf_counter()
        reason, code = "completed", EXIT_OK
        try:
            self._start_devices()
            self._loop()
        except StopRun as stop:
            reason, code = stop.reason, stop.exit_code
        except KeyboardInterrupt:
            reason, code = "interrupted (Ctrl-C)", EXIT_INTERRUPTED
        except (can.CanError, OSError) as exc:
            reason, code = f"CAN bus error: {bus_error_text(exc)}", EXIT_FAULT
        except BaseException:
            # a bug: make the hardware safe first, then let it surface with its traceback
            self.records.n = self.counters.ticks
            self._stop_devices()
            raise
        self.records.n = self.counters.ticks
        ok, shutdown = self._stop_devices()
        self.event("stop", reason=reason, shutdown=shutdown)
        return RunResult(self.records, self.counters, reason, code, self.scheme, c.loop.clock, self.period,
                         time.perf_counter() - wall0, self.events, shutdown, ok)

    def _loop(self) -> None:
        c = self.cfg.control
        T = self.period
        cols = self.records.columns
        col_t, col_thd, col_raw, col_sensed, col_vel, col_err = (cols[n] for n in (
            "t", "theta_d", "theta_raw", "sensed", "velocity", "error"))
        col_vd, col_va, col_late, col_lat, col_missed, col_cpu = (cols[n] for n in (
            "v_d", "v_a", "lateness", "latency", "missed", "cpu"))
        traj, params = c.trajectory, self.cfg.plant
        k1, k2 = c.controller.gains if c.controller.feedback else (0.0, 0.0)
        tuning = self.tuning
        law = TunableLaw(c.controller.gains, c.controller.feedback, traj) if tuning is not None else None
        ff_on = c.controller.feedforward
        t_ref_offset = 0.5 * T if c.controller.feedforward_at == "mid" else 0.0
        vlim, alim = c.safety.voltage_limit, c.safety.angle_limit
        lockstep = c.loop.clock == "sim"
        wait_timeout = c.loop.lockstep_timeout if lockstep else c.loop.encoder_timeout
        max_missed = c.loop.max_missed_in_row
        budget = c.loop.overrun_budget
        enc_id = self.encoder.position_id
        recv, pacer, master, amp, encoder = self.bus.recv, self.pacer, self.master, self.amp, self.encoder
        sensing, velocity, counters, sink = self.sensing, self.velocity, self.counters, self.sink
        observer = sensing if isinstance(sensing, StateSensing) else None   # estimates θ̇, wants V_a
        hb_every = max(1, round(self.layout.spec.heartbeat_period_ms / 1000.0 / T))
        clock = time.perf_counter
        raw_prev = raw_last = math.nan
        started = False
        pacer.start()
        for k in range(self.n_ticks):
            self.k = k
            # leftovers of the previous tick (status, truth, heartbeats) first
            msg = recv(0.0)
            while msg is not None:
                self._leftover(msg)
                msg = recv(0.0)
            if self._fault is not None:
                raise self._fault
            if tuning is not None and k >= tuning.next_tick:   # online tuning, in the slack before SYNC
                self._retune(tuning.poll(k), law, k * T)
                (k1, k2), traj = law.k, law.trajectory
            lateness = pacer.wait(k)
            t_sync = clock()
            counter = master.sync()
            self._status_tick = k
            if k % hb_every == 0 and k:
                master.heartbeat(STATE_OPERATIONAL)
            # wait for this SYNC's encoder answer
            reading = None
            deadline = t_sync + wait_timeout
            while True:
                remaining = deadline - clock()
                if remaining <= 0.0 and not lockstep:
                    break
                msg = recv(remaining if remaining > 0.0 else 0.0)
                if msg is None:
                    break
                if msg.arbitration_id == enc_id and not (msg.is_extended_id or msg.is_remote_frame
                                                         or msg.is_error_frame):
                    r = encoder.handle_position(msg.data, msg.timestamp)
                    if r is None:
                        self._malformed("encoder_position")
                        continue
                    if r.sync_counter != counter:
                        counters.stale_samples += 1
                        self._truth_tick = -1
                    else:
                        reading = r
                        self._truth_tick = k
                        break
                else:
                    self._handle_other(msg)
            t_sample = clock()
            t = k * T
            th_d, thd_d, _ = traj.at(t)
            if reading is not None and reading.valid:
                raw = reading.angle
                counters.missed_in_row = 0
            else:
                counters.missed_samples += 1
                counters.missed_in_row += 1
                col_missed[k] = 1
                if counters.missed_in_row >= max_missed:
                    counters.ticks = k + 1
                    col_t[k], col_thd[k] = t, th_d      # the row of the stop has its time
                    raise StopRun(f"encoder silent for {counters.missed_in_row} ticks in a row "
                                  f"(max_missed_in_row={max_missed})")
                # hold the course: extrapolate the last two samples (FOH prediction)
                if raw_last != raw_last:          # nothing received yet
                    raw = 0.0
                elif raw_prev != raw_prev:
                    raw = raw_last
                else:
                    raw = 2.0 * raw_last - raw_prev
                sink.event(t, "encoder_missing", tick=k)
            tr = t + t_ref_offset
            th_r, thd_r, thdd_r = traj.at(tr) if t_ref_offset else (th_d, thd_d, _)
            if not started:
                sensing.reset(raw, th_r)
                velocity.reset(raw, 0.0, th_r, thd_r)
                started = True
            raw_prev, raw_last = raw_last, raw
            if abs(raw) > alim:
                counters.ticks = k + 1
                col_t[k], col_thd[k], col_raw[k] = t, th_d, raw
                raise StopRun(f"angle limit: |θ| = {abs(raw):.4f} rad > angle_limit {alim} rad")
            sensed = sensing.update(raw, th_r)
            vel = velocity.update(sensed, th_r, thd_r) if observer is None else observer.velocity
            v_d = feedforward(params, th_r, thd_r, thdd_r) if ff_on else 0.0
            v_a = v_d + k1 * (th_r - sensed) + k2 * (thd_r - vel)
            if v_a > vlim:
                v_a = vlim
                counters.voltage_clamped += 1
            elif v_a < -vlim:
                v_a = -vlim
                counters.voltage_clamped += 1
            t_built = clock()
            amp.send(v_a)
            if observer is not None:
                observer.command(v_a)
            t_cmd = clock()
            latency = t_cmd - t_sync
            col_t[k] = t
            col_thd[k] = th_d
            if reading is not None:
                col_raw[k] = raw
            col_sensed[k] = sensed
            col_vel[k] = vel
            err = th_d - raw
            col_err[k] = err
            col_vd[k] = v_d
            col_va[k] = v_a
            col_late[k] = lateness
            col_lat[k] = latency
            self.last_error = err
            counters.ticks = k + 1
            sink.tick(k)
            col_cpu[k] = (t_built - t_sample) + (clock() - t_cmd)
            if not lockstep and lateness + latency > T:
                self._overrun(k, lateness + latency - T, budget)
        # collect the last tick's truth/status frames before stopping; the device sends the
        # amplifier status last, so in lockstep wait for it (another process may be slow)
        if lockstep:
            deadline = clock() + wait_timeout
            while self._status_seen != self._status_tick:
                remaining = deadline - clock()
                msg = recv(remaining) if remaining > 0.0 else None
                if msg is None:
                    break
                self._leftover(msg)
            msg = recv(0.0)
            while msg is not None:
                self._leftover(msg)
                msg = recv(0.0)
        if self._fault is not None:
            raise self._fault

    def _retune(self, changes: list, law: TunableLaw, t: float) -> None:
        """Apply (or log the refusal of) the parameter changes that arrived, at this tick boundary."""
        for ch in changes:
            if not ch.ok:
                self.event(EVENT_REFUSED, tick=self.k, name=ch.name, value=ch.value, reason=ch.reason)
                continue
            old, new = apply_change(ch, law, self.sensing, self.velocity, t)
            self.event(EVENT_APPLIED, tick=self.k, name=ch.name, old=old, new=new)

    def _overrun(self, k: int, over: float, budget: int | None) -> None:
        """Tick k's command went out ``over`` s after tick k+1 was due: count, log, apply the budget."""
        c = self.counters
        c.missed_deadlines += 1
        if over > c.max_overrun:
            c.max_overrun = over
        self.event("overrun", tick=k, overrun_us=round(over * 1e6, 1))
        if budget is not None and c.missed_deadlines > budget:
            raise StopRun(f"overrun budget exceeded: {c.missed_deadlines} ticks missed the "
                          f"{self.period * 1e3:g} ms deadline (overrun_budget {budget}), "
                          f"largest {c.max_overrun * 1e6:.0f} µs late")

    def _leftover(self, msg: can.Message) -> None:
        """A frame outside a tick's wait: an encoder sample then is late, the rest is handled."""
        if msg.arbitration_id == self.encoder.position_id:
            self._late_encoder(msg)
        else:
            self._handle_other(msg)
