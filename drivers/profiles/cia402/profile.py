"""``cia402``: a CiA 402 drive and a CiA 406 encoder, brought up over SDO (configs/cia402.yaml).

Bring-up (``configure``) uses canopen's RemoteNode with each device's EDS/DCF (via
rig.drivers.profiles.cia402.canopen_setup, no canopen Notifier): NMT reset communication and both boot-ups,
device types (0x1000), the encoder's scale (0x6001/0x6002/0x6003/0x6000), heartbeat
producers (0x1017) and the drive's consumer of the master (0x1016) with its abort option
(0x6007), the mode (0x6060, checked in 0x6061), the PDO maps (written, then read back: the
rig uses what the devices hold). ``activate`` starts the nodes, then walks the CiA 402 state
machine (rig.drivers.profiles.cia402.state) over SDO to "operation enabled".

Per tick only raw frames in the loop's thread: SYNC (with counter), the master heartbeat
every ``master_heartbeat_ms``, the encoder's TPDO and the drive's RPDO/TPDO at the offsets
read back. CiA 406 encoders do not echo the SYNC counter: in lockstep the first position
after SYNC k answers SYNC k (answers are matched to SYNCs by order); on the real clock an
answer is on time if its receive timestamp is not before the SYNC was sent and within the
answer timeout — both times on the host's time.time() clock, the base of python-can's (and
SocketCAN's kernel) receive timestamps. All 16 statusword bits are defined by CiA 402 (8–15
are used by real drives), so none marks a status malformed here.

Torque mode (0x6060 = 10): the command V of the control law becomes the target torque
τ = Ki·(V − Kb·ω̂)/Ra (0x6071, per-mille of the rated torque 0x6076). ω̂ is this component's
own estimate, the backward difference of the last two samples it read (held over a missing
sample): the loop passes only V, and a torque drive regulates current, so the back-EMF
term the law's V contains must be taken out here. Torque actual 0x6077 is reported back as
the V-equivalent τ·Ra/Ki + Kb·ω̂ for the applied-vs-command check.
"""
from __future__ import annotations

import dataclasses
import math
import struct
import time
from pathlib import Path
from typing import Any

import can
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from rig.config_io.strict_yaml import read_yaml
from rig.drivers.profiles.cia402 import state as sm
from rig.drivers.bus import bus_error_text, id_filters
from rig.drivers.profiles.cia402.config import Cia402Config, load_cia402, with_plant  # noqa: F401 (the profile's with_plant)
from rig.drivers.eds import has_object
from rig.drivers.profiles.cia402.cia406 import (OPERATING_ABSENT, PositionScale, code_sequence, default_range,
                                               range_absent)
from rig.drivers.profiles.cia402.needs import needs
from rig.drivers.profiles.cia402.canopen_setup import MappedPdo, eds_pdo_cob_ids, SdoLink, configure_pdo, default_pdo, read, read_back, write
from rig.drivers.canopen_ids import (EMCY_BASE, EMCY_NO_ERROR, HEARTBEAT_BASE, NMT_ID, NMT_RESET_COMM, NMT_START,
                                     NMT_STOP, STATE_BOOTUP, STATE_NAMES, STATE_OPERATIONAL, STATE_STOPPED,
                                     emcy_id, emcy_text, heartbeat_id, sdo_rx_id, sdo_tx_id)
from rig.drivers.system import (FrameStats, HardwareFault, KernelSync, Sample, SyncedSystem, SystemObserver, SystemTiming,
                                WallHeartbeat)

CONFIG_FILE = "cia402.yaml"
DRIVE_TYPE, ENCODER_TYPE = 0x0192, 0x0196
WALK_POLL_S = 0.002
REST_S = 0.5          # encoder.zero: rest — the count must not change for this long (s)
REST_SYNCS = 10       # lockstep: SYNCs (periods of simulated time) between two reads of 0x6004
REST_POLL_S = 0.01    # real clock: s between two reads of 0x6004


def load_config(path: Path | str) -> Cia402Config:
    return load_cia402(path)


def _eds_pdo_ids(cfg: Cia402Config) -> dict[str, list[int]]:
    return eds_pdo_cob_ids(cfg)


def input_mode(cfg: Cia402Config) -> str:
    """The plant's input under this config: the drive's operation (voltage | torque)."""
    return cfg.drive.operation


def rig_filters(cfg: Cia402Config, kernel_sync: bool = False) -> list[dict]:
    """Kernel filters for the frames the rig consumes (with kernel SYNC, the SYNC itself)."""
    ids = {cfg.sync_cob_id} if kernel_sync else set()
    for node in (cfg.drive.node, cfg.encoder.node):
        ids |= {sdo_tx_id(node), heartbeat_id(node), emcy_id(node)}
    ids.add(cfg.sim_truth_cob_id)
    return id_filters(sorted(ids | set(_eds_pdo_ids(cfg)["tpdo"])))


def as_recorded(cfg: Cia402Config) -> Cia402Config:
    """``cfg`` as a session recorded with it ran (rig replay --rerun): a cia402.yaml written before
    encoder.zero existed zeroed the angle at 0x6003, so without the key it is preset there, where a
    config of today defaults to rest."""
    encoder = read_yaml(cfg.source).get("encoder") or {}
    if isinstance(encoder, dict) and "zero" not in encoder:
        return dataclasses.replace(cfg, encoder=dataclasses.replace(cfg.encoder, zero="preset"))
    return cfg


def referenced_files(cfg: Cia402Config) -> list[Path]:
    """The files ``cfg`` names besides itself (its EDS/DCF files): rig init copies them."""
    return [cfg.eds_path(cfg.drive.eds), cfg.eds_path(cfg.encoder.eds)]


def bitrate(cfg: Cia402Config) -> int:
    return cfg.bitrate


def counts_per_rev(cfg: Cia402Config) -> int:
    return cfg.encoder.counts_per_rev


def used_ids(cfg: Cia402Config) -> dict[int, str]:
    ids = {NMT_ID: "nmt", cfg.sync_cob_id: "sync", heartbeat_id(cfg.master_node): "master_heartbeat",
           cfg.sim_truth_cob_id: "sim_truth"}
    for name, node in (("drive", cfg.drive.node), ("encoder", cfg.encoder.node)):
        ids.update({emcy_id(node): f"{name}_emcy", sdo_tx_id(node): f"{name}_sdo_tx", sdo_rx_id(node): f"{name}_sdo_rx",
                    heartbeat_id(node): f"{name}_heartbeat"})
    pdo = _eds_pdo_ids(cfg)
    ids.update({c: "tpdo" for c in pdo["tpdo"]})
    ids.update({c: "rpdo" for c in pdo["rpdo"]})
    return ids


def master_heartbeat_text(wall: bool, lockstep: bool) -> str:
    """How the master heartbeat was timed (the session's hardware record)."""
    if wall:
        return "wall time, sent by the bus (send_periodic)" + (", and on simulated ticks" if lockstep else "")
    return "simulated ticks" if lockstep else "wall time"


def _one_line(exc: Exception) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


class System(SyncedSystem):
    """The drive and the encoder of cia402.yaml on one bus, with the rig as NMT master and SYNC producer."""

    name = "cia402"

    def __init__(self, bus: can.BusABC, timing: SystemTiming, observer: SystemObserver,
                 stats: FrameStats, cfg: Cia402Config, direction: int = 1) -> None:
        super().__init__(bus, timing, observer, stats)
        self.cfg = cfg
        self.direction = direction       # rig.yaml encoder.direction: θ = direction × count × 2π/cpr
        d = cfg.drive
        self.torque = d.operation == "torque"
        self.command_unit = "V-equivalent" if self.torque else "V"
        self._sync = can.Message(arbitration_id=cfg.sync_cob_id, is_extended_id=False, data=bytearray(1))
        self._hb = can.Message(arbitration_id=heartbeat_id(cfg.master_node), is_extended_id=False, data=bytearray(1))
        self._counter = 0
        self._hb_every = max(1, round(cfg.master_heartbeat_ms / 1000.0 / timing.period))
        self._hb_next_wall = math.inf
        # an external bus: the bus sends the heartbeat on wall time, from activate() to deactivate();
        # in lockstep read() still sends one every master_heartbeat_ms of ticks too, for a device
        # that counts simulated time (sim-device --clock sim), which a run faster than real time
        # would otherwise starve (a consumer only ever restarts on a heartbeat: extra ones are harmless)
        self.wall_hb = WallHeartbeat(bus, heartbeat_id(cfg.master_node), cfg.master_heartbeat_ms / 1000.0) \
            if timing.wall_heartbeat else None
        self.node_state = {cfg.drive.node: None, cfg.encoder.node: None}   # the master's NMT view
        self.bootups: set[int] = set()
        self.link: SdoLink | None = None
        self.found: dict[str, Any] = {}
        self._emcy_code = {cfg.drive.node: 0, cfg.encoder.node: 0}
        self._last_angle = math.nan
        self._prev_angle = math.nan
        self._omega = [0.0, 0.0, 0.0, 0.0]      # ω̂ used for the command of tick k, at k % 4
        self._k = 0
        # kernel SYNC (loop.sync_source: kernel): the shared producer/pacing of drivers/system.py
        self.kernel_sync = KernelSync(bus, cfg.sync_cob_id, cfg.sync_counter_overflow, timing) \
            if timing.kernel_sync else None
        self.sync_stamps = None if self.kernel_sync is None else self.kernel_sync.stamps

    # -- bring-up --
    def _heartbeat_due(self) -> None:
        now = time.perf_counter()
        if now >= self._hb_next_wall:
            self._hb_next_wall = now + self.cfg.master_heartbeat_ms / 1000.0
            self._hb.data[0] = STATE_OPERATIONAL
            self.bus.send(self._hb)

    def _setup_frame(self, msg: can.Message) -> None:
        """During bring-up: boot-ups and heartbeats for the master's NMT view; EMCY noted."""
        if msg.is_error_frame:
            self._error_frame(msg)
            return
        cob = msg.arbitration_id
        node = cob - HEARTBEAT_BASE
        if node in self.node_state and len(msg.data) == 1:
            state = msg.data[0] & 0x7F
            self.node_state[node] = state
            if state == STATE_BOOTUP:
                self.bootups.add(node)
        elif cob - EMCY_BASE in self._emcy_code and len(msg.data) == 8:
            self._on_emcy(cob - EMCY_BASE, msg.data, msg.timestamp)

    def _check_eds(self) -> None:
        """Refuse, before any SDO transfer, a node whose EDS lacks an object the bring-up needs
        (needs.py): one line naming the node, the object and the file, not canopen's KeyError."""
        cfg = self.cfg
        for need in needs(cfg):
            node = self.drive_node if need.role == "drive" else self.enc_node
            if need.required and not has_object(node.object_dictionary, need.index, need.sub):
                eds = cfg.eds_path(cfg.drive.eds if need.role == "drive" else cfg.encoder.eds)
                raise HardwareFault(f"bring-up: {need.role} (node 0x{node.id:02X}) {need.label} is not in {eds}: "
                                    f"the bring-up needs it ({need.why})")

    def _check_identity(self) -> None:
        """cia402.yaml's pinned identity (drive/encoder.identity): 0x1018 vendor-ID and product code
        as found on the device, else a refusal naming node, expected and found."""
        for node, role, ident in ((self.drive_node, "drive", self.cfg.drive.identity),
                                  (self.enc_node, "encoder", self.cfg.encoder.identity)):
            for sub, key in ((1, "vendor"), (2, "product")):
                want = getattr(ident, key)
                if want is None:
                    continue
                found = self._sdo_step(f"{role} identity 0x1018:{sub:02X}", read, node, 0x1018, sub)
                if found != want:
                    raise HardwareFault(f"bring-up: {role} (node 0x{node.id:02X}) identity 0x1018:{sub:02X} {key}: "
                                        f"expected 0x{want:08X} (cia402.yaml {role}.identity.{key}), found "
                                        f"0x{found:08X}: not the device this config was written for")
            if ident.pinned:
                self.found.setdefault("bring_up", []).append(
                    f"{role} identity as pinned: " + ", ".join(f"{k} 0x{getattr(ident, k):08X}" for k in
                                                               ("vendor", "product") if getattr(ident, k) is not None))

    def _note_opt_out(self, absent: list[int]) -> None:
        """drive.safety_opt_out: said in the bring-up summary and recorded in the session, with what
        it covered (_check_eds has refused an absent 0x1016/0x6007 without it)."""
        opt = self.cfg.drive.safety_opt_out
        if opt is None:
            return
        objects = " and ".join(f"0x{i:04X}" for i in absent)
        what = (f"{objects} absent from the drive's EDS: no master-loss reaction on the drive itself"
                if absent else "not needed: 0x1016 and 0x6007 are in the drive's EDS and configured")
        self.found.setdefault("bring_up", []).append(f"drive safety opt-out (reason: {opt.reason}): {what}")
        self.observer.on_event("safety_opt_out", reason=opt.reason, absent=[f"0x{i:04X}" for i in absent])

    def _zero(self, preset: int | None) -> int:
        """The count at θ = 0. encoder.zero: preset, 0x6003 (``preset``, read already); rest, 0x6004
        once it has not changed for REST_S with the pendulum left alone (no command: the drive is not
        enabled yet). In lockstep the device's time moves only with SYNCs, so the watch sends
        REST_SYNCS of them between reads and counts simulated time (a rerun sees the same frames);
        on the real clock it reads every REST_POLL_S of wall time."""
        en, step, timing = self.enc_node, self._sdo_step, self.timing
        if preset is not None:
            self._zero_found("preset", f"encoder zero: preset, 0x6003 = {preset}", preset)
            return preset
        limit = timing.startup_timeout + REST_S     # to come to rest, then to stay still
        t = still_since = 0.0
        last = step("encoder 0x6004 (zero at rest)", read, en, 0x6004)
        wall0 = time.perf_counter()
        while t - still_since < REST_S - 1e-9:          # (the sum of REST_SYNCS periods is inexact)
            self.check_abort()                          # a stop request (Ctrl-C) ends the watch
            if timing.lockstep:
                for _ in range(REST_SYNCS):
                    self._counter = self._counter % self.cfg.sync_counter_overflow + 1
                    self._sync.data[0] = self._counter
                    self.bus.send(self._sync)
                t += REST_SYNCS * timing.period
            else:
                self._sleep_pumping(REST_POLL_S)
                t = time.perf_counter() - wall0
            now = step("encoder 0x6004 (zero at rest)", read, en, 0x6004)
            if now != last:
                last, still_since = now, t
            if t > limit and t - still_since < REST_S - 1e-9:
                raise HardwareFault(f"bring-up: encoder (node 0x{en.id:02X}) 0x6004 still changing after {limit:g} s "
                                    f"(loop.startup_timeout + {REST_S:g} s still): the pendulum is not at rest; let "
                                    f"it hang still, or set cia402.yaml encoder.zero: preset")
        self._zero_found("rest", f"encoder zero: rest, 0x6004 = {last} with the pendulum still for {REST_S:g} s", last)
        return last

    def _zero_found(self, mode: str, text: str, count: int) -> None:
        self.found["zero"] = {"mode": mode, "count": count}
        self.found.setdefault("bring_up", []).append(text)
        self.observer.on_event("bring_up_zero", mode=mode, count=count)

    def _sdo_step(self, what: str, fn, *args):
        try:
            return fn(*args)
        except SdoAbortedError as exc:
            raise HardwareFault(f"bring-up: {what}: the device refused ({exc})") from None
        except SdoCommunicationError as exc:
            raise HardwareFault(f"bring-up: {what}: no SDO answer within sdo_timeout_s {self.cfg.sdo_timeout_s:g} s "
                                f"× {self.cfg.sdo_retries} tries ({_one_line(exc)})") from None

    def configure(self) -> None:
        cfg, d, e = self.cfg, self.cfg.drive, self.cfg.encoder
        self.link = link = SdoLink(self.bus, cfg.sdo_timeout_s, cfg.sdo_retries, self._setup_frame, self._heartbeat_due)
        self.drive_node = link.add(d.node, str(cfg.eds_path(d.eds)))
        self.enc_node = link.add(e.node, str(cfg.eds_path(e.eds)))
        self._check_eds()
        # NMT reset communication; our own recv collects the boot-ups from that moment on, so none
        # is missed (canopen's wait_for_bootup only sees those after it was called)
        self.bus.send(can.Message(arbitration_id=NMT_ID, is_extended_id=False, data=bytes((NMT_RESET_COMM, 0))))
        timeout = self.timing.startup_timeout
        deadline = time.perf_counter() + timeout
        names = {d.node: "drive", e.node: "encoder"}
        while len(self.bootups) < 2:
            remaining = deadline - time.perf_counter()
            msg = self.bus.recv(remaining) if remaining > 0 else None
            if msg is None:
                missing = ", ".join(f"{names[n]} (node 0x{n:02X})" for n in names if n not in self.bootups)
                raise HardwareFault(f"no boot-up from {missing} within loop.startup_timeout {timeout:g} s "
                                    f"of NMT reset communication: is the device on this bus?")
            link.pump(msg)
        for n in sorted(self.bootups):
            self.observer.on_event("boot_up", node=names[n])
        dn, en = self.drive_node, self.enc_node
        step = self._sdo_step
        dtypes = {}
        for node, name, want in ((dn, "drive", DRIVE_TYPE), (en, "encoder", ENCODER_TYPE)):
            dtype = dtypes[name] = step(f"{name} device type 0x1000", read, node, 0x1000)
            if dtype & 0xFFFF != want:
                raise HardwareFault(f"bring-up: {name} (node 0x{node.id:02X}) device type 0x1000 = 0x{dtype:08X}: "
                                    f"not a CiA {want & 0xFFF:d} device (low 16 bits 0x{want:04X})")
            self.found[f"{name}_device_type"] = f"0x{dtype:08X}"
        self._check_identity()
        # encoder scale; the objects CiA 406 lets an encoder omit get the standard's meaning
        def optional(index: int) -> int | None:
            return step(f"encoder 0x{index:04X}", read, en, index) if has_object(en.object_dictionary, index) else None

        defaults = []
        cpr = step("encoder 0x6001", read, en, 0x6001)
        if cpr != e.counts_per_rev:
            raise HardwareFault(f"bring-up: encoder 0x6001 measuring units per revolution = {cpr}, but "
                                f"cia402.yaml encoder.counts_per_rev is {e.counts_per_rev}")
        total = optional(0x6002)
        preset = step("encoder 0x6003", read, en, 0x6003) if e.zero == "preset" else None
        operating = optional(0x6000)
        if operating is None:
            operating = 0
            defaults.append(OPERATING_ABSENT)
        if total is None:
            total, why = default_range(dtypes["encoder"], operating, cpr, optional(0x6501), optional(0x6502))
            defaults.append(range_absent(dtypes["encoder"], why))
        preset = self._zero(preset)
        try:
            self.scale = PositionScale(total, preset)
        except ValueError as exc:
            raise HardwareFault(f"bring-up: encoder: {exc}") from None
        # reported, not applied: the angle's sign is rig.yaml encoder.direction's
        self.found["code_sequence"] = f"0x6000 bit 0 = {operating & 1}: counts increase {code_sequence(operating)}"
        self.found["encoder_direction"] = self.direction
        if defaults:
            self.found["defaults"] = defaults
            for text in defaults:
                self.observer.on_event("bring_up_default", text=text)
        # heartbeats: producers, and the drive's consumer of the master with its reaction
        step("drive 0x1017", write, dn, 0x1017, 0, d.heartbeat_ms)
        step("encoder 0x1017", write, en, 0x1017, 0, e.heartbeat_ms)
        absent = [index for index in (0x1016, 0x6007) if not has_object(dn.object_dictionary, index)]
        if 0x1016 not in absent:
            step("drive 0x1016", write, dn, 0x1016, 1, (cfg.master_node << 16) | d.consumer_timeout_ms)
        if 0x6007 not in absent:
            step("drive 0x6007", write, dn, 0x6007, 0, d.abort_option)
        self._note_opt_out(absent)
        # mode
        mode = d.torque.mode if self.torque else d.voltage.mode
        step("drive 0x6060", write, dn, 0x6060, 0, mode)
        shown = step("drive 0x6061", read, dn, 0x6061)
        if shown != mode:
            raise HardwareFault(f"bring-up: drive reports mode {shown} in 0x6061 after 0x6060 = {mode} "
                                f"({'cyclic synchronous torque' if self.torque else 'voltage mode'} not supported?)")
        if self.torque:
            self.rated_mNm = step("drive 0x6076", read, dn, 0x6076)
            if not self.rated_mNm > 0:
                raise HardwareFault("bring-up: drive rated torque 0x6076 is 0")
            ms = d.torque.interpolation_period_ms or max(1, round(self.timing.period * 1000))
            step("drive 0x60C2", write, dn, 0x60C2, 1, ms)
            step("drive 0x60C2", write, dn, 0x60C2, 2, -3)
        self._map_pdos()
        self._build_fast_path()

    def _map_pdos(self) -> None:
        d = self.cfg.drive
        dn, en, step = self.drive_node, self.enc_node, self._sdo_step
        cmd_entry = 0x60710010 if self.torque else d.voltage.command.mapping_entry()
        act_entry = 0x60770010 if self.torque else d.voltage.actual.mapping_entry()
        self._act_obj = (act_entry >> 16, (act_entry >> 8) & 0xFF)
        self._cmd_obj = (cmd_entry >> 16, (cmd_entry >> 8) & 0xFF)
        plan = (("encoder TPDO", en, en.tpdo, 0x6004, [0x60040020], 1, 0x1800, 0x1A00),
                ("drive RPDO", dn, dn.rpdo, 0x6040, [0x60400010, cmd_entry], d.rpdo_transmission, 0x1400, 0x1600),
                ("drive TPDO", dn, dn.tpdo, 0x6041, [0x60410010, act_entry], 1, 0x1800, 0x1A00))
        self.pdos: dict[str, MappedPdo] = {}
        refused_all = {}
        for what, node, maps, key, entries, trans, cb, mb in plan:
            try:
                number = default_pdo(maps, key)
            except KeyError as exc:
                raise HardwareFault(f"bring-up: {what}: {exc}") from None
            refused = step(f"{what} mapping", configure_pdo, node, maps, number, entries, trans, cb, mb)
            if refused:
                refused_all[what] = refused
                self.observer.on_event("pdo_write_refused", pdo=what, writes=refused)
            self.pdos[what] = step(f"{what} read-back", read_back, node, maps, number)
        self.found["pdos"] = {k: v.describe() for k, v in self.pdos.items()}
        if refused_all:
            self.found["refused_writes"] = refused_all

    def _need(self, what: str, index: int, sub: int = 0) -> tuple[int, str]:
        pdo = self.pdos[what]
        where = pdo.find(index, sub)
        if not pdo.valid:
            raise HardwareFault(f"bring-up: {what} {pdo.number} (COB-ID 0x{pdo.cob_id:03X}) is not valid on the device")
        if where is None:
            raise HardwareFault(f"bring-up: {what} {pdo.number} holds {', '.join(pdo.describe()['entries']) or 'nothing'}"
                                f" after mapping: it lacks 0x{index:04X}:{sub:02X}")
        return where

    def _build_fast_path(self) -> None:
        """Offsets and codecs of the three PDOs, from the read-back maps."""
        enc, st, rp = self.pdos["encoder TPDO"], self.pdos["drive TPDO"], self.pdos["drive RPDO"]
        for what, pdo in (("encoder TPDO", enc), ("drive TPDO", st)):
            if not 1 <= pdo.trans <= 240 or pdo.trans != 1:
                raise HardwareFault(f"bring-up: {what} transmission type {pdo.trans}: the rig needs one per SYNC (1)")
        off, code = self._need("encoder TPDO", 0x6004)
        self._enc_id, self._enc_size = enc.cob_id, enc.size
        self._enc_unpack = struct.Struct("<" + code).unpack_from
        self._enc_off = off
        sw_off, sw_code = self._need("drive TPDO", 0x6041)
        act_off, act_code = self._need("drive TPDO", *self._act_obj)
        self._st_id, self._st_size = st.cob_id, st.size
        self._sw_unpack, self._sw_off = struct.Struct("<" + sw_code).unpack_from, sw_off
        self._act_unpack, self._act_off = struct.Struct("<" + act_code).unpack_from, act_off
        cw_off, cw_code = self._need("drive RPDO", 0x6040)
        cmd_off, cmd_code = self._need("drive RPDO", *self._cmd_obj)
        self._rpdo = can.Message(arbitration_id=rp.cob_id, is_extended_id=False, data=bytearray(rp.size))
        self._cw_pack = struct.Struct("<" + cw_code).pack_into
        self._cmd_pack = struct.Struct("<" + cmd_code).pack_into
        self._cw_off, self._cmd_off = cw_off, cmd_off
        self._rpdo_sync = rp.trans <= 240
        bits = struct.calcsize(cmd_code) * 8
        self._cmd_lo, self._cmd_hi = ((0, (1 << bits) - 1) if cmd_code.isupper() else
                                      (-(1 << (bits - 1)), (1 << (bits - 1)) - 1))
        d = self.cfg.drive
        if self.torque:
            m = self.cfg.motor
            self._act_scale = self.rated_mNm / 1e6 * m.Ra / m.Ki     # ‰ → V-equivalent
            self._cmd_inv = m.Ki / m.Ra * 1e6 / self.rated_mNm        # V-equivalent → ‰
            self._kb = m.Kb
        else:
            self._act_scale = d.voltage.actual.scale
            self._cmd_inv = 1.0 / d.voltage.command.scale
            self._kb = 0.0
        self._rad_per_count = self.direction * (2.0 * math.pi / self.cfg.encoder.counts_per_rev)
        self._signed = self.scale.signed_counts
        self._cw = sm.CONTROLWORD[sm.SHUTDOWN]
        c = self.cfg
        # COB-ID → (name counted when malformed, length, handler)
        self._dispatch = {self._st_id: ("drive_status", self._st_size, self._on_status),
                          c.sim_truth_cob_id: (f"0x{c.sim_truth_cob_id:03X}", 8, self._on_truth)}
        for node in (c.drive.node, c.encoder.node):
            self._dispatch[emcy_id(node)] = (f"0x{emcy_id(node):03X}", 8,
                                           lambda data, ts, node=node: self._on_emcy(node, data, ts))
            self._dispatch[heartbeat_id(node)] = (f"0x{heartbeat_id(node):03X}", 1,
                                            lambda data, ts, node=node: self._on_heartbeat(node, data))
        self._truth_unpack = struct.Struct("<ff").unpack

    def _start_heartbeat(self) -> None:
        """The master heartbeat from activate() on. External bus: the bus's periodic sender. Embedded
        device, real clock: due on wall time, sent from the waits. Embedded device, lockstep: one
        now, to arm the drive's consumer, and the next ones in read() on simulated ticks; its
        consumer counts simulated time, which stands still until the first SYNC, so sending more
        during the walk would only make the frames of reruns differ by how long the SDO waits took."""
        if self.wall_hb is not None:
            self.wall_hb.start(STATE_OPERATIONAL)
            return
        self._hb_next_wall = 0.0
        self._heartbeat_due()
        if self.timing.lockstep:
            self._hb_next_wall = math.inf

    def activate(self) -> None:
        """NMT start, then the CiA 402 walk over SDO: shutdown → switch on → enable operation."""
        self._start_heartbeat()
        self.bus.send(can.Message(arbitration_id=NMT_ID, is_extended_id=False, data=bytes((NMT_START, 0))))
        self.node_state = {n: STATE_OPERATIONAL for n in self.node_state}
        dn, timeout = self.drive_node, self.timing.startup_timeout
        deadline = time.perf_counter() + timeout
        state, sw, previous = "unknown", 0, None
        while True:
            sw = self._sdo_step("drive statusword 0x6041", read, dn, 0x6041)
            state = sm.decode_state(sw)
            if state == sm.OPERATION_ENABLED:
                break
            if time.perf_counter() > deadline:
                raise HardwareFault(f"drive did not reach operation enabled within loop.startup_timeout {timeout:g} s: "
                                    f"it stays in '{state}' (statusword 0x{sw:04X})")
            if state == sm.FAULT:
                if not self.cfg.drive.fault_reset:
                    code = (f"0x603F error code 0x{self._sdo_step('0x603F', read, dn, 0x603F):04X}"
                            if has_object(dn.object_dictionary, 0x603F) else "no 0x603F in its EDS")
                    raise HardwareFault(f"drive is in fault (statusword 0x{sw:04X}, {code}); drive.fault_reset is off")
                cws = (0x0000, sm.CW_FAULT_RESET)            # a rising edge of bit 7
            else:
                cmd = sm.WALK.get(state)
                cws = () if cmd is None else (sm.CONTROLWORD[cmd],)
            if state == previous:
                self._sleep_pumping(WALK_POLL_S)     # the drive did not move (yet): ask again shortly
            previous = state
            for cw in cws:
                self._sdo_step("drive controlword 0x6040", write, dn, 0x6040, 0, cw)
            self._heartbeat_due()
        self.observer.on_event("drive_enabled", statusword=f"0x{sw:04X}")
        self._cw = sm.CONTROLWORD[sm.ENABLE_OPERATION]
        self.write(0.0)
        self.link = None                     # canopen is done: nothing feeds it from here on
        if self.kernel_sync is not None:
            self.kernel_sync.start()         # the kernel sends SYNC from here on; the loop paces on it

    def _sleep_pumping(self, seconds: float) -> None:
        end = time.perf_counter() + seconds
        while True:
            remaining = end - time.perf_counter()
            if remaining <= 0:
                return
            if getattr(self.bus, "recv_never_waits", False):
                time.sleep(remaining)                # nothing can arrive meanwhile (InProcessBus's closed wire)
                return
            msg = self.bus.recv(remaining)
            if msg is None:
                continue
            self.link.pump(msg) if self.link is not None else self._leftover(msg)

    def deactivate(self) -> tuple[bool, str]:
        """RPDO shutdown at 0 command (and a SYNC, so a synchronous RPDO takes effect), NMT stop."""
        failed = self.stop_sync_producer()
        if self.wall_hb is not None:
            problem = self.wall_hb.stop()
            failed += [problem] if problem else []
        if hasattr(self, "_rpdo"):
            self._cw = sm.CONTROLWORD[sm.SHUTDOWN]
            for what, send in (("shutdown RPDO", lambda: self.write(0.0)),
                               ("SYNC", lambda: self.bus.send(self._sync) if self._rpdo_sync else None)):
                try:
                    send()
                except (can.CanError, OSError) as exc:
                    failed.append(f"{what} not sent ({bus_error_text(exc)})")
        for what, data in (("NMT stop", bytes((NMT_STOP, 0))),):
            try:
                self.bus.send(can.Message(arbitration_id=NMT_ID, is_extended_id=False, data=data))
            except (can.CanError, OSError) as exc:
                failed.append(f"{what} not sent ({bus_error_text(exc)})")
        try:
            self._hb.data[0] = STATE_STOPPED
            self.bus.send(self._hb)
        except (can.CanError, OSError) as exc:
            failed.append(f"stopped heartbeat not sent ({bus_error_text(exc)})")
        if failed:
            return False, ("FAILED: " + "; ".join(failed) +
                           " — the drive's heartbeat consumer (0x1016) and abort option 0x6007 must stop it")
        return True, "drive shut down (controlword 0x0006, 0 command), NMT stop sent"

    # -- per tick --
    def read(self, k: int) -> Sample:
        """SYNC k (and the master heartbeat when due), then the encoder's position TPDO.

        Kernel SYNC: tick k starts at the SYNC the kernel sent (received, or kept pending), and an
        answer is on time if its kernel receive timestamp is not before that SYNC's."""
        ks = self.kernel_sync
        s = self.sample
        if ks is not None:
            self._counter = ks.wait(k, s, self._leftover)     # frames before it belong to tick k-1
        self._status_tick = k
        self._k = k
        s.tick, s.received, s.valid, s.late = k, False, False, 0
        timing = self.timing
        lockstep = timing.lockstep
        if ks is None:
            self._counter = self._counter % self.cfg.sync_counter_overflow + 1
            self._sync.data[0] = self._counter
            t_sync = time.time()
            self.bus.send(self._sync)
        else:
            t_sync = s.sync_time
        if lockstep:
            if k % self._hb_every == 0 and k:       # simulated time: every master_heartbeat_ms of ticks
                self._hb.data[0] = STATE_OPERATIONAL
                self.bus.send(self._hb)
        else:
            self._heartbeat_due()                   # wall time: a late tick must not stretch the heartbeat
                                                    # (an external bus: never due, the bus sends it)
        clock, recv, enc_id, size = time.perf_counter, self.bus.recv, self._enc_id, self._enc_size
        deadline = (clock() if ks is None else s.sync_clock) + timing.answer_timeout
        while True:
            remaining = deadline - clock()
            if remaining <= 0.0 and not lockstep:
                break
            msg = recv(remaining if remaining > 0.0 else 0.0)
            if msg is None:
                break
            if msg.arbitration_id == enc_id and not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame):
                if len(msg.data) != size:
                    self._malformed("encoder_position")
                    continue
                if not lockstep and msg.timestamp < t_sync:
                    self.stats.stale_samples += 1      # received before this SYNC went out: an earlier answer
                    s.late += 1
                    self._truth_tick = -1
                    continue
                counts = self._signed(self._enc_unpack(msg.data, self._enc_off)[0])
                s.counts, s.angle, s.timestamp = counts, counts * self._rad_per_count, msg.timestamp
                s.received = s.valid = True
                self._truth_tick = k
                break
            if ks is not None and ks.is_sync(msg):
                ks.pending = msg                    # kernel SYNC: the next tick began, this answer is late
                break
            self._handle_other(msg)
        if s.valid:
            self._prev_angle, self._last_angle = self._last_angle, s.angle
        return s

    def write(self, command: float) -> None:
        data = self._rpdo.data
        self._cw_pack(data, self._cw_off, self._cw)
        if self.torque:
            prev, last = self._prev_angle, self._last_angle
            omega = (last - prev) / self.timing.period if prev == prev and last == last else 0.0
            self._omega[self._k & 3] = omega
            raw = round((command - self._kb * omega) * self._cmd_inv)
        else:
            raw = round(command * self._cmd_inv)
        lo, hi = self._cmd_lo, self._cmd_hi
        self._cmd_pack(data, self._cmd_off, hi if raw > hi else lo if raw < lo else raw)
        self.bus.send(self._rpdo)

    def describe(self) -> dict[str, Any]:
        return {"profile": self.name, "config": self.cfg.source, "operation": self.cfg.drive.operation,
                "rpdo_transmission": self.cfg.drive.rpdo_transmission,
                "master_heartbeat": master_heartbeat_text(self.wall_hb is not None, self.timing.lockstep),
                "sync_source": "kernel" if self.kernel_sync is not None else "python", **self.found}

    # -- frames --
    def _on_status(self, data: bytes, ts: float) -> None:
        sw = self._sw_unpack(data, self._sw_off)[0]
        raw = self._act_unpack(data, self._act_off)[0]
        d = self.drive
        state = sm.OPERATION_ENABLED if sw & 0x6F == 0x27 else sm.decode_state(sw)
        tick = self._status_tick
        d.tick, d.word, d.state = tick, sw, state
        d.enabled, d.fault = state == sm.OPERATION_ENABLED, state in (sm.FAULT, sm.FAULT_REACTION)
        d.limiting = bool(sw & sm.SW_INTERNAL_LIMIT)
        applied = raw * self._act_scale
        if self.torque:
            applied += self._kb * self._omega[(tick - 1) & 3] if tick >= 1 else 0.0
        d.applied = applied
        self.status_seen = tick
        self.observer.on_drive_status(d)
        if d.fault:
            code = self._emcy_code[self.cfg.drive.node]
            last = f"0x{code:04X} {emcy_text(code)}" if code else "none"
            self.raise_fault(f"drive reports {state} (statusword 0x{sw:04X}, last EMCY: {last})")

    def _on_emcy(self, node: int, data: bytes, ts: float) -> None:
        code, reg = struct.unpack_from("<HB", data)
        self._emcy_code[node] = code
        name = "drive" if node == self.cfg.drive.node else "encoder"
        text = emcy_text(code)
        self.observer.on_event("emcy", node=name, code=code, text=text, register=reg)
        if code != EMCY_NO_ERROR:
            self.raise_fault(f"{name} EMCY 0x{code:04X}: {text} (error register 0x{reg:02X})")

    def _on_heartbeat(self, node: int, data: bytes) -> None:
        state = data[0] & 0x7F
        self.node_state[node] = state
        if state != STATE_OPERATIONAL:
            name = "drive" if node == self.cfg.drive.node else "encoder"
            self.raise_fault(f"{name} (node 0x{node:02X}) heartbeat reports NMT state "
                             f"{STATE_NAMES.get(state, hex(state))}, not operational")

    def _late_position(self, msg: can.Message) -> bool:
        if len(msg.data) != self._enc_size:
            self._malformed("encoder_position")
            return False
        return True
