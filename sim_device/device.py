"""The simulated encoder and servo amplifier, playing their CANopen roles on a bus.

The device is event driven: every received frame (and a periodic poll) first advances
the plant to the event's time under the voltage held so far, then acts. In ``sim``
(lockstep) clock mode each SYNC advances simulated time by exactly one period, so a run
is deterministic whatever the machine's speed; in ``real`` clock mode the plant
integrates the wall-clock time that really passed between events.
"""
from __future__ import annotations

import math
from math import floor as _floor
from dataclasses import dataclass, field
from typing import Annotated, Callable, Literal

import can
from pydantic import Field

from rig.drivers.canopen_ids import (EMCY_MASTER_LOST, EMCY_NO_ERROR, NMT_PRE_OPERATIONAL, NMT_RESET_COMM,
                                     NMT_RESET_NODE, NMT_START, NMT_STOP, STATE_BOOTUP, STATE_OPERATIONAL,
                                     STATE_PRE_OPERATIONAL, STATE_STOPPED)
from rig.drivers.profiles.rig_nodes.protocol import (CW_ENABLE_OPERATION, CW_FAULT_RESET, ENC_READY, SW_FAULT,
                                                     SW_OPERATION_ENABLED, SW_READY, SW_VOLTAGE_LIMIT, CanLayout)
from rig.config_io.strict_yaml import ConfigError
from rig.plant import PendulumParams, PlantOverride

from rig.sim_device.device_base import DeviceBase
from rig.sim_device.faults import FaultConfig, FaultInjector
from rig.sim_device.plant import LinearPlant, make_plant

ClockMode = Literal["sim", "real"]
# sim.yaml encoder_mounting → the factor of the normal mounting's count: the physical frame is θ's
# (positive where a positive voltage turns the pendulum, eq. 8), and a normally mounted encoder
# counts up with it; reversed on the shaft it counts the other way; detached it never turns
MOUNT_SIGN = {"normal": 1, "reversed": -1, "detached": 0}


@dataclass(frozen=True)
class SimConfig:
    """Options of the simulated device (configs/sim.yaml)."""

    nonlinear: bool = False              # use sin θ instead of θ in the gravity term
    quantiser: Literal["floor", "round"] = "floor"
    voltage_limit: Annotated[float, Field(gt=0, le=1000)] = 12.0   # amplifier output rail, V
    initial_angle: Annotated[float, Field(ge=-math.pi, le=math.pi)] = 0.0   # rad from the hanging equilibrium
    initial_velocity: Annotated[float, Field(ge=-100, le=100)] = 0.0        # rad/s
    truth_output: bool = True            # send the sim_truth frame (unquantised angle) after each sample
    # how the encoder sits on the shaft: normal (count grows with θ), reversed (the negated count
    # of the normal mounting), detached (not on this shaft: the count stays 0)
    encoder_mounting: Literal["normal", "reversed", "detached"] = "normal"
    master_timeout_ms: Annotated[float, Field(gt=0, le=10_000)] | None = None   # None: the layout's amplifier_master_timeout_ms
    # the cia402 drive's heartbeat consumer (0x1016): sim counts the device clock (simulated time in
    # lockstep), wall counts wall time in any clock, as every real device does
    master_heartbeat_clock: Literal["sim", "wall"] = "sim"
    # the cia402 device: wall seconds it spends on each SYNC, as a slow host would (a lockstep run
    # then goes slower than real time)
    sync_delay_s: Annotated[float, Field(ge=0, le=1.0)] = 0.0
    faults: FaultConfig = field(default_factory=FaultConfig)   # fault injection (sim_device/faults.py)
    plant: PlantOverride = field(default_factory=PlantOverride)  # physics differing from rig.yaml's model

    def __post_init__(self) -> None:
        """The rule between fields (each field's own range is declared above)."""
        if self.nonlinear and self.plant.coulomb > 0.0:
            raise ValueError("plant.coulomb: friction is simulated on the linear plant only (nonlinear is true)")


class NodeState:
    """NMT state of one simulated node."""

    def __init__(self, node_id: int) -> None:
        self.node_id = node_id
        self.state = STATE_PRE_OPERATIONAL

    def apply(self, command: int, target: int) -> bool:
        if target not in (0, self.node_id):
            return False
        if command == NMT_START:
            self.state = STATE_OPERATIONAL
        elif command == NMT_STOP:
            self.state = STATE_STOPPED
        elif command in (NMT_PRE_OPERATIONAL, NMT_RESET_NODE, NMT_RESET_COMM):
            self.state = STATE_PRE_OPERATIONAL
        else:
            return False
        return True

    @property
    def operational(self) -> bool:
        return self.state == STATE_OPERATIONAL


class SimDevice(DeviceBase):
    """Encoder + amplifier + motor-pendulum. ``send`` is called with every outgoing frame."""

    # Its attributes as slots (and a __dict__ for anything else, e.g. a test's patched method): CPython
    # 3.11 keeps at most 29 dict attributes inline, and this device has over 60; past that every
    # attribute load and method call of its per-frame path went through a dict (callgrind: 2,200 of
    # 85,000 instructions a lockstep tick)
    __slots__ = (
        "__dict__", "_Kb", "_Ra", "_amp_codec", "_amp_data", "_amp_emcy", "_amp_fault_at", "_amp_hb",
        "_amp_msg", "_amp_pack", "_answers", "_cmd_dlc", "_cmd_scale", "_cmd_unpack", "_emcy_codec",
        "_enc_codec", "_enc_data", "_enc_hb", "_enc_msg", "_enc_pack", "_handlers", "_last_counter",
        "_linear_cache", "_mount", "_next_hb", "_overflow", "_per_amp", "_per_volt", "_real", "_round", "_send",
        "_send_many", "_send_one", "_sim", "_t_first", "_tick", "_truth_codec", "_truth_data", "_truth_msg",
        "_truth_pack", "amp_enabled", "amp_fault", "amplifier", "applied", "cfg", "clock", "encoder",
        "events", "faults", "hb_period", "last_master", "layout", "malformed_frames", "master_lost_at",
        "master_lost_events", "master_timeout", "now", "omega", "on_event", "params", "period", "plant",
        "rad_per_count", "syncs", "t", "theta", "unknown_frames", "voltage_cmd",
    )

    def __init__(self, layout: CanLayout, params: PendulumParams, cfg: SimConfig, clock: ClockMode,
                 period: float, send: Callable[[can.Message], None],
                 on_event: Callable[[str, float, dict], None] | None = None) -> None:
        self.layout, self.cfg, self.clock, self.period = layout, cfg, clock, period
        for name, default in (("master_heartbeat_clock", "sim"), ("sync_delay_s", 0.0)):
            if getattr(cfg, name) != default:
                raise ConfigError("sim.yaml", name, "played by the cia402 simulated device only "
                                  "(--hardware cia402); rig_nodes' amplifier has its master watchdog")
        self.faults = FaultInjector(cfg.faults, layout, send) if cfg.faults.active else None
        self._send = self.faults.send if self.faults is not None else send
        self._amp_fault_at = cfg.faults.amp_fault_at_s
        self.on_event = on_event
        self.events: list[tuple[float, str, dict]] = []   # rare: faults raised, master lost
        self.now = 0.0                    # device time of the event being handled
        params = cfg.plant.apply(params)     # sim.yaml's plant section: simulated physics only
        self.plant = make_plant(params, cfg.nonlinear, cfg.plant.coulomb)
        # the lockstep SYNC path steps a linear plant inline, through its table of transitions
        self._linear_cache = self.plant.transitions if type(self.plant) is LinearPlant else None
        self.params = params
        self.theta, self.omega = cfg.initial_angle, cfg.initial_velocity
        self.t = 0.0                      # time of the plant state, s (device clock)
        self.voltage_cmd = 0.0            # last commanded voltage, V
        self.applied = 0.0                # voltage the amplifier drives now, V
        self.amp_enabled = False
        self.amp_fault = 0                # EMCY code of an active fault, 0 = none
        self.syncs = 0
        self._tick = 0                    # lockstep: SYNC periods since the first SYNC (from counter deltas)
        self._last_counter: int | None = None
        self._t_first = 0.0
        self._overflow = layout.spec.sync_counter_overflow
        self.last_master = None           # device time of the last SYNC / master heartbeat
        self.master_lost_at: float | None = None   # device time the watchdog cut the output
        self.encoder = NodeState(layout.nodes.encoder)
        self.amplifier = NodeState(layout.nodes.amplifier)
        self.rad_per_count = layout.rad_per_count
        self._round = cfg.quantiser == "round"
        self._mount = MOUNT_SIGN[cfg.encoder_mounting]
        timeout = cfg.master_timeout_ms if cfg.master_timeout_ms is not None else \
            layout.spec.amplifier_master_timeout_ms
        self.master_timeout = timeout / 1000.0
        self.hb_period = layout.spec.heartbeat_period_ms / 1000.0
        self._next_hb = 0.0
        self.unknown_frames = 0
        self.malformed_frames = 0
        self.master_lost_events = 0

        def msg(name: str) -> can.Message:
            codec = layout.codecs[name]
            return can.Message(arbitration_id=codec.cob_id, is_extended_id=False, data=bytearray(codec.dlc))

        self._enc_msg, self._amp_msg, self._truth_msg = msg("encoder_position"), msg("amplifier_status"), \
            msg("sim_truth")
        self._answers = (self._enc_msg, self._truth_msg, self._amp_msg)
        self._send_many: Callable[[tuple[can.Message, ...]], None] | None = None   # send_answers_with():
        self._send_one: Callable[[can.Message], None] | None = None   # ... and the send it stands in for
        self._enc_hb, self._amp_hb = msg("encoder_heartbeat"), msg("amplifier_heartbeat")
        self._amp_emcy = msg("amplifier_emcy")
        self._enc_codec, self._amp_codec, self._truth_codec = layout.encoder_position, \
            layout.amplifier_status, layout.sim_truth
        self._emcy_codec = layout.amplifier_emcy
        # raw counts per A and per V of the status frame: can.yaml's scales (1 mA/bit, 1 mV/bit by default)
        self._per_amp, self._per_volt = 1.0 / layout.amplifier_status.scales[1], 1.0 / layout.amplifier_status.scales[2]
        c = layout.codecs
        # the SYNC path reads these directly (it runs for every tick)
        self._sim = clock == "sim"
        self._real = clock == "real"
        self._enc_pack = self._enc_codec.struct.pack_into
        self._truth_pack = self._truth_codec.struct.pack_into
        self._amp_pack = self._amp_codec.struct.pack_into
        self._enc_data, self._truth_data, self._amp_data = self._enc_msg.data, self._truth_msg.data, \
            self._amp_msg.data
        self._Kb, self._Ra = params.Kb, params.Ra
        cmd = layout.amplifier_command
        self._cmd_dlc, self._cmd_unpack, self._cmd_scale = cmd.dlc, cmd.unpack, cmd.scales[1]
        self._handlers: dict[int, Callable[[can.Message, float], None]] = {
            c["sync"].cob_id: self._on_sync,
            c["amplifier_command"].cob_id: self._on_command,
            c["nmt"].cob_id: self._on_nmt,
            c["master_heartbeat"].cob_id: self._on_master_heartbeat,
        }

    # -- physics --
    def advance(self, now: float) -> None:
        """Integrate the plant from its state time to ``now`` under the applied voltage."""
        dt = now - self.t
        if dt > 0.0:
            self.theta, self.omega = self.plant.step(self.theta, self.omega, self.applied, dt)
            self.t = now

    def _update_applied(self) -> None:
        if self.amp_enabled and not self.amp_fault and self.amplifier.state == STATE_OPERATIONAL:
            lim = self.cfg.voltage_limit
            v = self.voltage_cmd
            self.applied = lim if v > lim else -lim if v < -lim else v
        else:
            self.applied = 0.0

    # -- frame handling --
    def boot(self, now: float) -> None:
        """Boot-up heartbeats (CANopen state 0x00), as a node sends on power-up."""
        self.t = now
        self._next_hb = now + self.hb_period
        for m in (self._enc_hb, self._amp_hb):
            m.data[0] = STATE_BOOTUP
            self._send(m)

    def _on_sync(self, msg: can.Message, now: float) -> None:
        data = msg.data
        if len(data) != 1:
            self.malformed_frames += 1
            return
        counter = data[0]
        if self._sim:
            # lockstep time is SYNC time; the counter's step says how many SYNCs passed (some may be lost)
            last = self._last_counter
            if last is None:
                self._t_first = self.t
            else:
                self._tick += (counter - last) % self._overflow
            self._last_counter = counter
            now = self._t_first + self._tick * self.period
            faults = self.faults
            if faults is not None:
                self.now = faults.now = now
                faults.release(now)
        self.now = now
        self.syncs += 1
        if now - self.t > 0.0:            # advance(now), inline: this runs every tick
            self.theta, self.omega = self.plant.step(self.theta, self.omega, self.applied, now - self.t)
            self.t = now
        self.last_master = now
        self._answer_sync(counter)
        self.poll(now)

    def send_answers_with(self, send_many: Callable[[tuple[can.Message, ...]], None]) -> None:
        """Send the three answers of a SYNC (encoder, truth, status) in one call of ``send_many``
        (the in-process wire's ``deliver_many``) instead of three of the device's ``send``. It stands
        in for that send only: with faults injected, or once ``_send`` is replaced (a test's faulty
        device), every frame goes through ``_send`` as before."""
        if self.faults is None:
            self._send_many, self._send_one = send_many, self._send

    def _answer_sync(self, counter: int) -> None:
        """The answers to SYNC ``counter`` at the plant's state now, in bus order: the encoder's
        position, the simulator's truth right after it, the amplifier's status last."""
        send = self._send
        enc_on = self.encoder.state == STATE_OPERATIONAL
        amp_on = self.amplifier.state == STATE_OPERATIONAL
        truth = enc_on and self.cfg.truth_output
        burst = truth and amp_on and send is self._send_one     # all three in one call (send_answers_with)
        if enc_on:
            q = self.theta / self.rad_per_count              # counts(), inline
            # the packers are called through locals: CPython 3.11 does not specialise a call through
            # an attribute the instance holds
            pack = self._enc_pack
            n = round(q) if self._round else _floor(q)
            mount = self._mount
            pack(self._enc_data, 0, n if mount == 1 else mount * n, counter, ENC_READY)
            if not burst:
                send(self._enc_msg)
            if truth:
                pack = self._truth_pack
                pack(self._truth_data, 0, self.theta, self.omega)
                if not burst:
                    send(self._truth_msg)
        if amp_on:
            applied, fault, enabled = self.applied, self.amp_fault, self.amp_enabled
            sw = SW_READY
            if enabled and not fault:
                sw |= SW_OPERATION_ENABLED
            if fault:
                sw |= SW_FAULT
            if applied != self.voltage_cmd and enabled and not fault:
                sw |= SW_VOLTAGE_LIMIT
            i_raw = round((applied - self._Kb * self.omega) / self._Ra * self._per_amp)   # params.current, _sat16 inline
            v_raw = round(applied * self._per_volt)
            pack = self._amp_pack
            pack(self._amp_data, 0, sw, 32767 if i_raw > 32767 else -32768 if i_raw < -32768 else i_raw,
                 32767 if v_raw > 32767 else -32768 if v_raw < -32768 else v_raw)
            if burst:
                send_many = self._send_many
                send_many(self._answers)                     # encoder, truth, status: bus order
            else:
                send(self._amp_msg)

    # -- lockstep port: the wire's route calls these directly (see lockstep_port_handlers) --
    def lockstep_port_handlers(self) -> dict[int, Callable[[can.Message], None]]:
        """SYNC and command handlers for an inline port in lockstep without fault injection.

        Each does exactly what the port's generic path does with that frame — ``handle``, the
        frame's handler, then the runner's ``poll`` at the device time the frame arrived — in one
        Python call instead of four or five (this runs for two frames of every tick). Empty in
        real time or with faults injected: those keep the generic path."""
        if not self._sim or self.faults is not None:
            return {}
        c = self.layout.codecs
        return {c["sync"].cob_id: self._port_sync, c["amplifier_command"].cob_id: self._port_command}

    def _port_sync(self, msg: can.Message) -> None:
        """handle() + _on_sync + poll(t) for one SYNC (lockstep, no faults); the same floats."""
        if msg.is_error_frame or msg.is_remote_frame:
            return
        t = self.t                                   # the runner's "now": the device time before the SYNC
        data = msg.data
        if len(data) != 1:
            self.malformed_frames += 1
            self.poll(t)
            return
        counter = data[0]
        last = self._last_counter
        if last is None:
            self._t_first = t
        else:
            self._tick += (counter - last) % self._overflow
        self._last_counter = counter
        now = self._t_first + self._tick * self.period
        self.syncs += 1
        if now - t > 0.0:
            dt = now - t
            cache = self._linear_cache
            if cache is not None:                    # LinearPlant.step, inline: the same products and sums
                co = cache.get(dt)
                p11, p12, p21, p22, g1, g2 = co if co is not None else self.plant.coefficients(dt)
                theta, omega, v = self.theta, self.omega, self.applied
                self.theta, self.omega = (p11 * theta + p12 * omega + g1 * v,
                                          p21 * theta + p22 * omega + g2 * v)
            else:
                self.theta, self.omega = self.plant.step(self.theta, self.omega, self.applied, dt)
            self.t = now
        self.last_master = now
        self._answer_sync(counter)
        # poll(now), then the runner's poll(t ≤ now): only an injected amplifier fault or a heartbeat
        # can fall due, and only at now; each poll leaves its time in self.now
        if self._amp_fault_at is not None or now >= self._next_hb:
            self.poll(now)
        self.now = t

    def _port_command(self, msg: can.Message) -> None:
        """handle() + _on_command + poll(t) for one amplifier command (lockstep, no faults)."""
        if msg.is_error_frame or msg.is_remote_frame:
            return
        data = msg.data
        if len(data) != self._cmd_dlc:
            self.malformed_frames += 1
        else:
            self._apply_command(data)
        t = self.t
        if self._amp_fault_at is not None or t >= self._next_hb:
            self.poll(t)
        else:
            self.now = t

    def _on_command(self, msg: can.Message, now: float) -> None:
        data = msg.data
        if len(data) != self._cmd_dlc:
            self.malformed_frames += 1
            return
        if self._real:
            self.advance(now)
        self._apply_command(data)

    def _apply_command(self, data: bytes) -> None:
        """The amplifier command's controlword and voltage, as the drive takes them (both paths)."""
        unpack = self._cmd_unpack
        cw, raw_v = unpack(data)
        if cw & CW_FAULT_RESET:
            if self.amp_fault:
                self.amp_fault = 0
                self._emcy(EMCY_NO_ERROR)
            self.amp_enabled = False
        else:
            self.amp_enabled = (cw & CW_ENABLE_OPERATION) == CW_ENABLE_OPERATION
        self.voltage_cmd = raw_v * self._cmd_scale
        self._update_applied()

    def _on_nmt(self, msg: can.Message, now: float) -> None:
        if len(msg.data) != 2:
            self.malformed_frames += 1
            return
        if self.clock == "real":
            self.advance(now)
        command, target = msg.data[0], msg.data[1]
        for node, hb in ((self.encoder, self._enc_hb), (self.amplifier, self._amp_hb)):
            if node.apply(command, target) and command in (NMT_RESET_NODE, NMT_RESET_COMM):
                hb.data[0] = STATE_BOOTUP      # a reset node announces itself, as on power-up
                self._send(hb)
        if not self.amplifier.operational:
            self.amp_enabled = False
        self._update_applied()

    def _on_master_heartbeat(self, msg: can.Message, now: float) -> None:
        if self.clock == "sim":
            return   # lockstep time only moves with SYNC
        self.last_master = now

    def _watchdog_armed(self) -> bool:
        return self.amp_enabled and not self.amp_fault and self.last_master is not None

    def poll(self, now: float) -> None:
        """Timers: heartbeats, delayed frames, an injected amplifier fault and, in real time,
        the amplifier's master watchdog (consumer-heartbeat style: no SYNC or master heartbeat
        for master_timeout → output off, EMCY 0x8130)."""
        self.now = now
        faults = self.faults
        if faults is not None:
            faults.now = now
            faults.release(now)
        if self._real and self._watchdog_armed() and now >= self.last_master + self.master_timeout:
            self.master_lost_at = now
            self.master_lost_events += 1
            self._raise_fault(EMCY_MASTER_LOST, now, after_master_s=now - self.last_master)
        if self._amp_fault_at is not None and now >= self._amp_fault_at:
            self._amp_fault_at = None
            self._raise_fault(self.cfg.faults.amp_fault_code, now, injected=True)
        if now >= self._next_hb:
            self._next_hb = now + self.hb_period
            self._enc_hb.data[0] = self.encoder.state
            self._amp_hb.data[0] = self.amplifier.state
            self._send(self._enc_hb)
            self._send(self._amp_hb)

    def due_at(self) -> float:
        """Device time of the next timer (heartbeat, watchdog, delayed frame, injected fault)."""
        t = self._next_hb
        if self.clock == "real" and self._watchdog_armed():
            t = min(t, self.last_master + self.master_timeout)
        if self.faults is not None:
            due = self.faults.due()
            if due is not None:
                t = min(t, due)
        if self._amp_fault_at is not None:
            t = min(t, self._amp_fault_at)
        return t

    def next_timer(self, now: float) -> float:
        """Seconds until the next timer is due."""
        t = self.due_at()
        return t - now if t > now else 0.0

    def _raise_fault(self, code: int, now: float, **detail: object) -> None:
        """Amplifier fault: output off at once, latched until a fault reset, EMCY sent."""
        if self.clock == "real":
            self.advance(now)
        self.amp_fault = code
        self._update_applied()
        self._emcy(code)
        self.record_event("amp_fault", now, code=code, **detail)

    def _emcy(self, code: int) -> None:
        self._emcy_codec.struct.pack_into(self._amp_emcy.data, 0, code, 0x01 if code else 0x00, b"\0" * 5)
        self._send(self._amp_emcy)


def _sat16(x: float) -> int:
    n = round(x)
    return 32767 if n > 32767 else -32768 if n < -32768 else n
