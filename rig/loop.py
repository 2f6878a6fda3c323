"""The 1 kHz feed-forward + state-feedback loop over CAN (paper Fig. 5, eq. 9–10).

Each tick: SYNC → wait for the encoder's answer → sensing stage → θ_d, V_d, e → command
V_a = V_d + K·e to the amplifier. The loop knows drivers and control, never frame bytes.
Everything per tick is stored into preallocated arrays; logging goes to a sink that only
enqueues. Safety: voltage clamp, angle limit, encoder-loss limit, amplifier faults, Ctrl-C
— each ends the run with the amplifier disabled and NMT stop sent.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import can

from drivers.amplifier import AmplifierDriver
from drivers.encoder import EncoderDriver
from drivers.master import Master
from drivers.protocol import (EMCY_NO_ERROR, NMT_START, NMT_STOP, STATE_OPERATIONAL, STATE_STOPPED,
                              emcy_text)

from .config import RigConfig
from .model import feedforward
from .pacing import LockstepPacer, RealTimePacer
from .records import TickRecords
from .sensing import VelocityEstimator, make_sensing
from .sink import NullSink, SessionSink, TappedBus

EXIT_OK, EXIT_FAULT, EXIT_INTERRUPTED = 0, 1, 130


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
    missed_deadlines: int = 0      # ticks whose command went out after the next tick's deadline
    unknown_frames: int = 0
    malformed_frames: int = 0
    voltage_clamped: int = 0
    frames_rx: int = 0
    frames_tx: int = 0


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


class ControlLoop:
    def __init__(self, cfg: RigConfig, bus: can.BusABC, sink: SessionSink | None = None) -> None:
        self.cfg = cfg
        c = cfg.control
        self.sink = sink or NullSink()
        self.bus = TappedBus(bus, self.sink)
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
        self.sensing = make_sensing(self.scheme, self.period, c.sensing.sensing_config())
        self.velocity = VelocityEstimator(self.period, c.sensing.velocity_config())
        self.pacer = RealTimePacer(self.period, c.loop.spin_us) if c.loop.clock == "real" \
            else LockstepPacer(self.period)
        self.k = 0                       # current tick, read by the status thread
        self.last_error = math.nan       # read by the status thread
        self._truth_id = cfg.layout.sim_truth.cob_id
        self._truth = cfg.layout.sim_truth
        self._last_sample_tick = -1
        lay = cfg.layout
        self._dispatch = {
            lay.amplifier_status.cob_id: self._on_amp_status,
            lay.amplifier_emcy.cob_id: self._on_amp_emcy,
            lay.encoder_emcy.cob_id: self._on_enc_emcy,
            lay.amplifier_heartbeat.cob_id: self.amp.handle_heartbeat,
            lay.encoder_heartbeat.cob_id: self.encoder.handle_heartbeat,
            lay.sim_truth.cob_id: self._on_truth,
        }
        self._fault: StopRun | None = None

    # -- frame handlers (everything but the encoder position) --
    def _on_amp_status(self, data: bytes, ts: float) -> None:
        s = self.amp.handle_status(data, ts)
        if s is None:
            return
        if self._last_sample_tick >= 0:
            self.records.columns["v_applied"][self._last_sample_tick] = s.voltage
        if s.fault and self._fault is None:
            self._fault = StopRun(f"amplifier reports fault (statusword 0x{s.statusword:04X}, "
                                  f"last EMCY: {emcy_text(self.amp.emcy_code)})")

    def _on_amp_emcy(self, data: bytes, ts: float) -> None:
        code = self.amp.handle_emcy(data, ts)
        if code is None:
            return
        self.event("emcy", node="amplifier", code=code, text=emcy_text(code))
        if code != EMCY_NO_ERROR and self._fault is None:
            self._fault = StopRun(f"amplifier EMCY 0x{code:04X}: {emcy_text(code)}")

    def _on_enc_emcy(self, data: bytes, ts: float) -> None:
        code = self.encoder.handle_emcy(data, ts)
        if code is None:
            return
        self.event("emcy", node="encoder", code=code, text=emcy_text(code))
        if code != EMCY_NO_ERROR and self._fault is None:
            self._fault = StopRun(f"encoder EMCY 0x{code:04X}: {emcy_text(code)}")

    def _on_truth(self, data: bytes, ts: float) -> None:
        if len(data) != self._truth.dlc:
            self.counters.malformed_frames += 1
            return
        if self._last_sample_tick >= 0:
            self.records.columns["theta_true"][self._last_sample_tick] = self._truth.unpack(data)[0]

    def event(self, kind: str, **data: object) -> None:
        t = self.k * self.period
        self.events.append((t, kind, data))
        self.sink.event(t, kind, **data)

    def _handle_other(self, msg: can.Message) -> None:
        handler = self._dispatch.get(msg.arbitration_id)
        if handler is None or msg.is_error_frame or msg.is_remote_frame:
            self.counters.unknown_frames += 1
            return
        handler(msg.data, msg.timestamp)

    # -- the run --
    def _start_devices(self) -> None:
        self.master.heartbeat(STATE_OPERATIONAL)
        self.master.nmt(NMT_START, 0)
        self.amp.enable(0.0)
        self.event("start", scheme=self.scheme, clock=self.cfg.control.loop.clock)

    def _stop_devices(self) -> None:
        try:
            self.amp.disable()
            self.master.nmt(NMT_STOP, 0)
            self.master.heartbeat(STATE_STOPPED)
        except (can.CanError, OSError) as exc:
            self.event("stop_failed", error=str(exc))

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
            reason, code = f"CAN bus error: {exc}", EXIT_FAULT
        self.records.n = self.counters.ticks
        self._stop_devices()
        self.event("stop", reason=reason)
        return RunResult(self.records, self.counters, reason, code, self.scheme, c.loop.clock, self.period,
                         time.perf_counter() - wall0, self.events)

    def _loop(self) -> None:
        c = self.cfg.control
        T = self.period
        cols = self.records.columns
        col_t, col_thd, col_raw, col_sensed, col_vel, col_err = (cols[n] for n in (
            "t", "theta_d", "theta_raw", "sensed", "velocity", "error"))
        col_vd, col_va, col_late, col_lat, col_missed = (cols[n] for n in (
            "v_d", "v_a", "lateness", "latency", "missed"))
        traj, params = c.trajectory, self.cfg.plant
        k1, k2 = c.controller.gains if c.controller.feedback else (0.0, 0.0)
        ff_on = c.controller.feedforward
        t_ref_offset = 0.5 * T if c.controller.feedforward_at == "mid" else 0.0
        vlim, alim = c.safety.voltage_limit, c.safety.angle_limit
        lockstep = c.loop.clock == "sim"
        wait_timeout = c.loop.lockstep_timeout if lockstep else c.loop.encoder_timeout
        max_missed = c.loop.max_missed_in_row
        enc_id = self.encoder.position_id
        recv, pacer, master, amp, encoder = self.bus.recv, self.pacer, self.master, self.amp, self.encoder
        sensing, velocity, counters, sink = self.sensing, self.velocity, self.counters, self.sink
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
                self._handle_other(msg) if msg.arbitration_id != enc_id else self._stale()
                msg = recv(0.0)
            if self._fault is not None:
                raise self._fault
            lateness = pacer.wait(k)
            t_sync = clock()
            counter = master.sync()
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
                if msg.arbitration_id == enc_id:
                    r = encoder.handle_position(msg.data, msg.timestamp)
                    if r is None:
                        continue          # malformed: counted by the driver
                    if r.sync_counter != counter:
                        counters.stale_samples += 1
                    else:
                        reading = r
                        break
                else:
                    self._handle_other(msg)
            t = k * T
            th_d, thd_d, _ = traj.at(t)
            if reading is not None and reading.valid:
                raw = reading.angle
                counters.missed_in_row = 0
                self._last_sample_tick = k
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
            if not started:
                sensing.reset(raw)
                velocity.reset(raw, 0.0)
                started = True
            raw_prev, raw_last = raw_last, raw
            if abs(raw) > alim:
                counters.ticks = k + 1
                col_t[k], col_thd[k], col_raw[k] = t, th_d, raw
                raise StopRun(f"angle limit: |θ| = {abs(raw):.4f} rad > angle_limit {alim} rad")
            sensed = sensing.update(raw)
            vel = velocity.update(sensed)
            tr = t + t_ref_offset
            th_r, thd_r, thdd_r = traj.at(tr) if t_ref_offset else (th_d, thd_d, _)
            v_d = feedforward(params, th_r, thd_r, thdd_r) if ff_on else 0.0
            v_a = v_d + k1 * (th_r - sensed) + k2 * (thd_r - vel)
            if v_a > vlim:
                v_a = vlim
                counters.voltage_clamped += 1
            elif v_a < -vlim:
                v_a = -vlim
                counters.voltage_clamped += 1
            amp.send(v_a)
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
            if not lockstep and lateness + latency > T:
                counters.missed_deadlines += 1
            self.last_error = err
            counters.ticks = k + 1
            sink.tick(k)
        # collect the last tick's status/truth frames before stopping
        if lockstep:
            end = clock() + 0.05
            while clock() < end:
                msg = recv(0.005)
                if msg is None:
                    break
                if msg.arbitration_id != enc_id:
                    self._handle_other(msg)
        if self._fault is not None:
            raise self._fault

    def _stale(self) -> None:
        self.counters.stale_samples += 1
