"""A simulated CiA 402 drive and CiA 406 encoder on the motor-pendulum (``--hardware cia402``).

Same physics as the default profile (rig.sim_device.plant, same quantiser, same lockstep
clock: each SYNC is one period, counted by the SYNC counter). What differs is how the nodes
speak: an object dictionary per node from its EDS with an SDO server (od_server), PDOs as
the master mapped them (TPDOs on SYNC by transmission type, RPDOs applied on reception
(255) or at the next SYNC (1..240)), the CiA 402 state machine of rig.drivers.profiles.cia402.state,
modes via 0x6060/0x6061, a heartbeat producer from 0x1017 and a consumer from 0x1016 with
the abort connection option 0x6007, all timed on the device clock (simulated time in
lockstep). In cyclic synchronous torque (10) the drive regulates current, so the back-EMF
term is gone from the plant: it is driven by the commanded torque itself.
"""
from __future__ import annotations

import dataclasses
import math
import struct
import time
from typing import Callable

import can

from rig.drivers.profiles.cia402 import state as sm
from rig.drivers.bus import id_filters
from rig.drivers.canopen_ids import (EMCY_MASTER_LOST, NMT_ID, NMT_PRE_OPERATIONAL, NMT_RESET_COMM, NMT_RESET_NODE,
                                     NMT_START, NMT_STOP, STATE_BOOTUP, STATE_OPERATIONAL, STATE_PRE_OPERATIONAL,
                                     STATE_STOPPED, emcy_id, heartbeat_id, sdo_rx_id)
from rig.drivers.profiles.cia402.canopen_setup import eds_pdo_cob_ids
from rig.drivers.profiles.cia402.config import Cia402Config

from rig.sim_device.device import MOUNT_SIGN, ClockMode, SimConfig
from rig.sim_device.device_base import DeviceBase
from rig.sim_device.od_server import (ABORT_NOT_MAPPABLE, ABORT_PDO_LENGTH, ABORT_RANGE, ABORT_STATE, Entry,
                                     ObjectDictionary, SdoServer)
from rig.config_io.strict_yaml import ConfigError
from rig.plant import PendulumParams

from rig.sim_device.plant import make_plant

__all__ = ["Device", "device_filters"]

VOLTAGE_MODE, TORQUE_MODE = -1, 10   # the modes the simulated drive has (-1: its manufacturer voltage mode)
PDO_INVALID = 0x80000000
CODE_SEQUENCE_CCW = 0x0001   # 0x6000 bit 0 (CiA 406): set, the position increases counter-clockwise
TRUTH = struct.Struct("<ff")
EMCY = struct.Struct("<HB5s")


def _sat(x: float, lo: int, hi: int) -> int:
    n = round(x)
    return hi if n > hi else lo if n < lo else n


def device_filters(cfg: Cia402Config) -> list[dict]:
    ids = [NMT_ID, cfg.sync_cob_id, sdo_rx_id(cfg.drive.node), sdo_rx_id(cfg.encoder.node), heartbeat_id(cfg.master_node)]
    return id_filters(sorted(set(ids + eds_pdo_cob_ids(cfg)["rpdo"])))


class _Pdo:
    """One PDO as the node holds it: COB-ID, transmission type, the (entry, struct) it carries."""

    __slots__ = ("cob", "valid", "trans", "entries", "struct", "count", "pending", "msg", "has_position")

    def __init__(self) -> None:
        self.cob, self.valid, self.trans, self.entries = 0, False, 255, []
        self.struct = struct.Struct("<")
        self.count, self.pending, self.msg, self.has_position = 0, None, None, False


class _Node:
    """NMT state, object dictionary, SDO server and PDOs of one simulated node."""

    def __init__(self, name: str, node_id: int, eds, send: Callable[[can.Message], None], device: "Device") -> None:
        self.name, self.node_id, self._send_msg = name, node_id, send
        self.od = ObjectDictionary(eds, node_id)
        self.state = STATE_PRE_OPERATIONAL
        self.sdo = SdoServer(self.od, node_id, self.send, check=device.check, written=device.written,
                             live=device.live)
        self.tpdos: list[_Pdo] = []
        self.rpdos: list[_Pdo] = []
        self.next_hb = math.inf
        self._hb = can.Message(arbitration_id=heartbeat_id(node_id), is_extended_id=False, data=bytearray(1))
        self.rebuild()

    def send(self, cob: int, data: bytes) -> None:
        self._send_msg(can.Message(arbitration_id=cob, is_extended_id=False, data=data))

    def heartbeat(self, state: int) -> None:
        self._hb.data[0] = state
        self._send_msg(self._hb)

    @property
    def hb_period(self) -> float:
        return self.od.get(0x1017) / 1000.0 if self.od.has(0x1017) else 0.0

    def rebuild(self) -> None:
        """PDO tables from the object dictionary (after a write to a PDO parameter or a reset)."""
        self.tpdos, self.rpdos = self._pdos(0x1800, 0x1A00), self._pdos(0x1400, 0x1600)

    def _pdos(self, comm: int, mapping: int) -> list[_Pdo]:
        od, out = self.od, []
        for n in range(512):
            if not od.has(comm + n, 1):
                continue
            p = _Pdo()
            cob = od.get(comm + n, 1)
            p.cob, p.valid = cob & 0x7FF, not cob & PDO_INVALID
            p.trans = od.get(comm + n, 2) if od.has(comm + n, 2) else 255
            if not od.has(mapping + n, 0):
                raise ConfigError(od.source, f"{self.name} (node 0x{self.node_id:02X}) 0x{comm + n:04X}",
                                  f"a PDO communication parameter without its mapping 0x{mapping + n:04X}")
            codes = "<"
            for sub in range(1, od.get(mapping + n, 0) + 1):
                e = self._mapped(mapping + n, sub)
                p.entries.append(e)
                codes += e.struct.format[1:]
                p.has_position |= e.index == 0x6004
            p.struct = struct.Struct(codes)
            p.msg = can.Message(arbitration_id=p.cob, is_extended_id=False, data=bytearray(p.struct.size))
            out.append(p)
        return out


    def _mapped(self, mapping: int, sub: int) -> Entry:
        """The object entry ``sub`` of mapping object ``mapping`` names; ConfigError (one line naming
        the EDS, the mapping and the object) if the simulator cannot play it: absent, or of a type
        it does not compute with (REAL32/64, 64-bit, strings)."""
        od = self.od
        where = f"{self.name} (node 0x{self.node_id:02X}) 0x{mapping:04X}:{sub:02X}"
        if not od.has(mapping, sub):
            raise ConfigError(od.source, where, "the mapping's entry count exceeds its sub-indices")
        entry = od.get(mapping, sub)
        index, osub = entry >> 16, (entry >> 8) & 0xFF
        e = od.entries.get((index, osub))
        if e is None:
            raise ConfigError(od.source, where, f"maps 0x{index:04X}:{osub:02X}, which the EDS does not declare")
        if e.struct is None:
            raise ConfigError(od.source, where, f"maps 0x{index:04X}:{osub:02X} ({e.name}), of a type the "
                              "simulated device cannot play in a PDO (it plays 8/16/32-bit integers)")
        return e


class Device(DeviceBase):
    """The drive (node ``drive.node``) and the encoder (``encoder.node``) with the pendulum."""

    def __init__(self, hw: Cia402Config, params: PendulumParams, cfg: SimConfig, clock: ClockMode,
                 period: float, send: Callable[[can.Message], None],
                 on_event: Callable[[str, float, dict], None] | None = None) -> None:
        self.hw, self.cfg, self.clock, self.period, self._send = hw, cfg, clock, period, send
        self.on_event = on_event
        self.events: list[tuple[float, str, dict]] = []
        params = cfg.plant.apply(params)     # sim.yaml's plant section: simulated physics only
        self.params = params
        self.behaviour = hw.simulated.behaviour
        self.plant = make_plant(params, cfg.nonlinear, cfg.plant.coulomb)
        # a current-regulated (torque) drive: the back-EMF term is gone from eq. 8; the plant is driven
        # by the torque as V-equivalent u = τ·Ra/Ki (so θ̈ = … + τ/J)
        self.torque_plant = make_plant(dataclasses.replace(params, Kb=0.0), cfg.nonlinear, cfg.plant.coulomb)
        self.theta, self.omega = cfg.initial_angle, cfg.initial_velocity
        self.t = 0.0
        self.now = 0.0
        self.applied = 0.0              # voltage (or V-equivalent torque input) the plant sees
        self.voltage_cmd = 0.0
        self.torque_raw = 0             # per-mille commanded
        self.limiting = False
        self.syncs = 0
        self._tick = 0
        self._last_counter: int | None = None
        self._t_first = 0.0
        self.state402 = sm.SWITCH_ON_DISABLED
        self._last_cw = 0
        self.last_master_hb: float | None = None     # device time (wall: perf_counter) of the last one
        self.master_lost_at: float | None = None
        self._hb_wall = cfg.master_heartbeat_clock == "wall"   # the consumer counts wall time
        self._sync_delay = cfg.sync_delay_s
        self._round = cfg.quantiser == "round"
        self._mount = MOUNT_SIGN[cfg.encoder_mounting]
        self.rad_per_count = 2.0 * math.pi / hw.encoder.counts_per_rev
        self.unknown_frames = 0
        self.faults = None              # no fault injection for this profile's device (DeviceBase.handle)
        self.drive = _Node("drive", hw.drive.node, hw.eds_path(hw.drive.eds), self._tx, self)
        self.encoder = _Node("encoder", hw.encoder.node, hw.eds_path(hw.encoder.eds), self._tx, self)
        self.nodes = (self.encoder, self.drive)
        self._sdo_node = self.drive
        vm = hw.drive.voltage
        self._cmd_obj, self._act_obj = (vm.command.index, vm.command.subindex), (vm.actual.index, vm.actual.subindex)
        self._cmd_scale, self._act_scale = vm.command.scale, vm.actual.scale
        self._act_range = vm.actual.raw_range
        self._truth = can.Message(arbitration_id=hw.sim_truth_cob_id, is_extended_id=False, data=bytearray(8))
        self._rebuild_dispatch()
        self._refresh()

    # -- plumbing --
    def _tx(self, msg: can.Message) -> None:
        self._send(msg)

    def _rebuild_dispatch(self) -> None:
        d: dict[int, Callable[[can.Message, float], None]] = {
            NMT_ID: self._on_nmt, self.hw.sync_cob_id: self._on_sync,
            sdo_rx_id(self.drive.node_id): lambda m, t: self._on_sdo(self.drive, m, t),
            sdo_rx_id(self.encoder.node_id): lambda m, t: self._on_sdo(self.encoder, m, t),
        }
        consumer = self.drive.od.get(0x1016, 1) if self.drive.od.has(0x1016, 1) else 0
        self.consumer_timeout = (consumer & 0xFFFF) / 1000.0      # 0x1016 sub 1: T in ms
        if consumer & 0xFFFF:
            d[heartbeat_id((consumer >> 16) & 0x7F)] = self._on_master_heartbeat
        for node in self.nodes:
            for p in node.rpdos:
                if p.valid:
                    d[p.cob] = lambda m, t, p=p, node=node: self._on_rpdo(node, p, m, t)
        self._handlers = d


    # -- physics (the same integration as rig.sim_device.device.SimDevice) --
    def advance(self, now: float) -> None:
        dt = now - self.t
        if dt > 0.0:
            plant = self.torque_plant if self._torque_mode else self.plant
            self.theta, self.omega = plant.step(self.theta, self.omega, self.applied, dt)
            self.t = now

    def _refresh(self) -> None:
        """Cached views of objects the per-SYNC path reads (after a write or a reset)."""
        od = self.encoder.od
        self._torque_mode = self.drive.od.has(0x6061) and self.drive.od.get(0x6061) == TORQUE_MODE
        operating = od.get(0x6000) if od.has(0x6000) else 0
        self._range = self._wraps_at(operating)
        self._preset = od.get(0x6003) if od.has(0x6003) else 0
        self._ccw = bool(operating & CODE_SEQUENCE_CCW)

    def _wraps_at(self, operating: int) -> int:
        """Where this encoder's position wraps: 0x6002, or, for an EDS without it, what an encoder of
        its type (0x1000 bits 16-31, CiA 406) does — single-turn absolute (1): its resolution, 0x6001
        with scaling on (0x6000 bit 2) else 0x6501; multi-turn (2, 3): 0x6501 × 0x6502; anything
        else, or a multi-turn one without those objects, the 32 bits of 0x6004."""
        od = self.encoder.od
        if od.has(0x6002):
            return od.get(0x6002)
        kind = od.get(0x1000) >> 16 if od.has(0x1000) else 0
        scaled = od.get(0x6001) if od.has(0x6001) and operating & 0x4 else 0
        resolution = od.get(0x6501) if od.has(0x6501) else 0
        turns = od.get(0x6502) if od.has(0x6502) else 0
        if kind == 1 and (scaled or resolution or od.has(0x6001)):
            return scaled or resolution or od.get(0x6001)
        if kind in (2, 3) and resolution and turns:
            return resolution * turns
        return 1 << 32

    def _driving(self) -> bool:
        return self.state402 == sm.OPERATION_ENABLED and self.drive.state == STATE_OPERATIONAL and \
            self.behaviour != "silent"

    def _update_applied(self) -> None:
        od = self.drive.od
        self.limiting = False
        if not self._driving():
            self.applied = 0.0
            return
        if self._torque_mode:
            raw = self.torque_raw
            lim = od.get(0x6072)
            if abs(raw) > lim:
                raw, self.limiting = (lim if raw > 0 else -lim), True
            tau = raw * od.get(0x6076) / 1e6            # per-mille of the rated torque (mN·m) → N·m
            self.applied = tau * self.params.Ra / self.params.Ki
        else:
            lim, v = self.cfg.voltage_limit, self.voltage_cmd
            self.applied = lim if v > lim else -lim if v < -lim else v
            self.limiting = self.applied != v

    # -- object dictionary hooks --
    def live(self, index: int, sub: int) -> int | None:
        if index == 0x6041 and sub == 0:
            return self.statusword()
        if index == 0x6004 and sub == 0:
            return self._position_raw()
        if (index, sub) == self._act_obj:
            return self._actual_raw()
        if index == 0x6077 and sub == 0:
            return self._torque_actual()
        return None

    def statusword(self) -> int:
        sw = sm.STATUS_WORD[self.state402] | sm.SW_REMOTE
        if self.state402 in (sm.READY, sm.SWITCHED_ON, sm.OPERATION_ENABLED, sm.QUICK_STOP):
            sw |= sm.SW_VOLTAGE_ENABLED
        if self.limiting:
            sw |= sm.SW_INTERNAL_LIMIT
        return sw

    def _position_raw(self) -> int:
        """0x6004 as this encoder reports it, from the physics: the frame is θ's, and the encoder is
        mounted so that (sim.yaml encoder_mounting normal) θ growing turns its shaft clockwise as
        the encoder sees it; reversed, counter-clockwise; detached, not at all. CiA 406: with the
        code-sequence bit (0x6000 bit 0) clear the position increases clockwise, set
        counter-clockwise; it is the preset 0x6003 at θ = 0 and wraps at the total range."""
        clockwise = self._mount * self.counts()
        return (self._preset + (-clockwise if self._ccw else clockwise)) % self._range

    def _actual_raw(self) -> int:
        lo, hi = self._act_range
        return 0 if self._torque_mode or not self._driving() else _sat(self.applied / self._act_scale, lo, hi)

    def _torque_actual(self) -> int:
        if not self._torque_mode or not self._driving():
            return 0
        return _sat(self.applied * self.params.Ki / self.params.Ra * 1e6 / self.drive.od.get(0x6076), -32768, 32767)

    def check(self, index: int, sub: int, value: int) -> int | None:
        """Refuse writes the standard refuses (an SDO abort code), before the value is stored."""
        node = self._sdo_node
        od = node.od
        if 0x1400 <= index < 0x1600 or 0x1800 <= index < 0x1A00:
            if sub == 1:
                old = od.get(index, 1)
                if not old & PDO_INVALID and not value & PDO_INVALID and (old ^ value) & 0x7FF:
                    return ABORT_STATE      # COB-ID change of a valid PDO
            return None
        if 0x1600 <= index < 0x1800 or 0x1A00 <= index < 0x1C00:
            comm = index - 0x200
            if not od.get(comm, 1) & PDO_INVALID:
                return ABORT_STATE          # mapping of a valid PDO
            if sub == 0:
                bits = 0
                for s in range(1, value + 1):
                    if not od.has(index, s):
                        return ABORT_RANGE
                    e = od.get(index, s)
                    target = od.entries.get((e >> 16, (e >> 8) & 0xFF))
                    if target is None or not target.mappable or target.bits != e & 0xFF:
                        return ABORT_NOT_MAPPABLE
                    bits += e & 0xFF
                if bits > 64:
                    return ABORT_PDO_LENGTH
            elif od.get(index, 0) != 0:
                return ABORT_STATE          # entries are written with sub 0 = 0 (CiA 301)
        return None

    def written(self, index: int, sub: int, value: int) -> None:
        node = self._sdo_node
        if 0x1400 <= index < 0x1C00:
            node.rebuild()
            self._rebuild_dispatch()
        elif index == 0x1016:
            self._rebuild_dispatch()
            self.last_master_hb = None      # armed again by the next master heartbeat
        elif index == 0x1017:
            p = node.hb_period
            node.next_hb = self.now + p if p > 0 else math.inf
        elif node is self.drive:
            self._drive_object(index, sub, value)
        else:
            self._refresh()

    def _drive_object(self, index: int, sub: int, value: int) -> None:
        od = self.drive.od
        if index == 0x6040:
            self._controlword(value)
        elif index == 0x6060:
            if value in (VOLTAGE_MODE, TORQUE_MODE):
                od.set(0x6061, 0, value)
                self._refresh()
        elif (index, sub) == self._cmd_obj:
            self.voltage_cmd = value * self._cmd_scale
        elif index == 0x6071:
            self.torque_raw = value
        self._update_applied()

    def _controlword(self, cw: int) -> None:
        if self.behaviour == "refuse_enable":
            state, _ = self.state402, None
        else:
            state, _ = sm.next_state(self.state402, cw, self._last_cw)
        self._last_cw = cw
        if state != self.state402:
            self.state402 = state

    # -- frames --
    def boot(self, now: float) -> None:
        self.t = self.now = now
        for node in self.nodes:
            node.heartbeat(STATE_BOOTUP)

    def _on_sdo(self, node: _Node, msg: can.Message, now: float) -> None:
        if node.state == STATE_STOPPED:
            return                          # CiA 301: no SDO in stopped
        if self.clock == "real":
            self.advance(now)
        self.now = now if self.clock == "real" else self.now
        self._sdo_node = node
        node.sdo.handle(bytes(msg.data))

    def _on_nmt(self, msg: can.Message, now: float) -> None:
        if len(msg.data) != 2:
            return
        if self.clock == "real":
            self.advance(now)
            self.now = now
        command, target = msg.data[0], msg.data[1]
        for node in self.nodes:
            if target not in (0, node.node_id):
                continue
            if command == NMT_START:
                node.state = STATE_OPERATIONAL
            elif command == NMT_STOP:
                node.state = STATE_STOPPED
                if node is self.drive:
                    self._abort_connection("NMT stop")
            elif command == NMT_PRE_OPERATIONAL:
                node.state = STATE_PRE_OPERATIONAL
            elif command in (NMT_RESET_NODE, NMT_RESET_COMM):
                self._reset(node, command == NMT_RESET_NODE)
        self._rebuild_dispatch()
        self._update_applied()

    def _reset(self, node: _Node, application: bool) -> None:
        """Defaults restored (all objects on reset node, 0x1000–0x1FFF on reset communication), boot-up."""
        for (index, _sub), e in node.od.entries.items():
            if application or index < 0x2000:
                e.value = e.default
        node.rebuild()
        self._refresh()
        node.state = STATE_PRE_OPERATIONAL
        node.next_hb = math.inf
        if node is self.drive:
            self.state402, self._last_cw, self.last_master_hb = sm.SWITCH_ON_DISABLED, 0, None
            self.voltage_cmd, self.torque_raw = 0.0, 0
        node.heartbeat(STATE_BOOTUP)

    def _on_master_heartbeat(self, msg: can.Message, now: float) -> None:
        if len(msg.data) != 1:
            return
        # lockstep: simulated time is the time of the last SYNC; real clock: the frame's time;
        # a wall-time consumer (sim.yaml master_heartbeat_clock: wall): when it was handled
        self.last_master_hb = time.perf_counter() if self._hb_wall else now if self.clock == "real" else self.now

    def _on_rpdo(self, node: _Node, p: _Pdo, msg: can.Message, now: float) -> None:
        if node.state != STATE_OPERATIONAL or len(msg.data) < p.struct.size:
            return
        if p.trans <= 240:
            p.pending = bytes(msg.data)     # synchronous: applied at the next SYNC
            return
        if self.clock == "real":
            self.advance(now)
        self._apply_rpdo(node, p, msg.data)

    def _apply_rpdo(self, node: _Node, p: _Pdo, data) -> None:
        self._sdo_node = node
        for e, v in zip(p.entries, p.struct.unpack_from(data)):
            e.value = v
            if node is self.drive:
                self._drive_object(e.index, e.sub, v)

    def _on_sync(self, msg: can.Message, now: float) -> None:
        if len(msg.data) > 1:
            return
        if self._sync_delay:
            time.sleep(self._sync_delay)    # sim.yaml sync_delay_s: a slow host
        if self.clock == "sim":
            if self._last_counter is None:
                self._t_first = self.t
            else:
                step = (msg.data[0] - self._last_counter) % self.hw.sync_counter_overflow if msg.data else 1
                self._tick += step
            self._last_counter = msg.data[0] if msg.data else 0
            now = self._t_first + self._tick * self.period
        self.now = now
        self.syncs += 1
        self.advance(now)
        for node in self.nodes:
            for p in node.rpdos:
                if p.pending is not None:
                    data, p.pending = p.pending, None
                    self._apply_rpdo(node, p, data)
        self._check_consumer(now)
        for node in self.nodes:
            if node.state != STATE_OPERATIONAL:
                continue
            for p in node.tpdos:
                if not p.valid or not 1 <= p.trans <= 240:
                    continue
                p.count += 1
                if p.count < p.trans:
                    continue
                p.count = 0
                live = self.live
                values = []
                for e in p.entries:
                    v = live(e.index, e.sub)
                    values.append(e.value if v is None else v)
                p.struct.pack_into(p.msg.data, 0, *values)
                self._send(p.msg)
                if p.has_position and self.cfg.truth_output:
                    TRUTH.pack_into(self._truth.data, 0, self.theta, self.omega)
                    self._send(self._truth)
        self.poll(now)

    # -- timers --
    def _check_consumer(self, now: float) -> None:
        T = self.consumer_timeout
        if not (T > 0 and self.last_master_hb is not None):
            return
        t = time.perf_counter() if self._hb_wall else now
        if t > self.last_master_hb + T:
            after = t - self.last_master_hb
            self.last_master_hb = None
            self.master_lost_at = now
            self._emcy(EMCY_MASTER_LOST)
            self._abort_connection("heartbeat consumer", after_master_s=after)

    def _abort_connection(self, why: str, **detail: object) -> None:
        """0x6007: 1 fault, 2 disable voltage, 3 quick stop (then 0 V)."""
        if self.clock == "real":
            self.advance(self.now)
        option = self.drive.od.get(0x6007) if self.drive.od.has(0x6007) else 1
        if self.state402 in (sm.OPERATION_ENABLED, sm.SWITCHED_ON, sm.READY, sm.QUICK_STOP):
            self.state402 = sm.FAULT if option == 1 else sm.QUICK_STOP if option == 3 else sm.SWITCH_ON_DISABLED
        self._update_applied()
        if self.state402 == sm.QUICK_STOP:
            self.applied = 0.0
        if why == "heartbeat consumer":       # the event the sim-device CLI prints: EMCY sent, 0 V
            self.record_event("amp_fault", self.now, code=EMCY_MASTER_LOST, reason=why, option=option, **detail)

    def _emcy(self, code: int) -> None:
        if self.drive.od.has(0x1001):
            self.drive.od.set(0x1001, 0, 0x11 if code else 0)
        self.drive.send(emcy_id(self.drive.node_id), EMCY.pack(code, 0x11 if code else 0, bytes(5)))

    def poll(self, now: float) -> None:
        if self.clock == "real":
            self.now = now
            self._check_consumer(now)
        elif self._hb_wall:
            self._check_consumer(now)
        for node in self.nodes:
            if now >= node.next_hb:
                p = node.hb_period
                node.next_hb = now + p if p > 0 else math.inf
                node.heartbeat(node.state)

    def due_at(self) -> float:
        t = min(node.next_hb for node in self.nodes)
        if self.clock == "real" and self.last_master_hb is not None and self.consumer_timeout > 0:
            t = min(t, self.last_master_hb + self.consumer_timeout + 1e-6)
        return t

    def next_timer(self, now: float) -> float:
        t = self.due_at()
        return t - now if t > now else 0.0
