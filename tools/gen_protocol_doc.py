#!/usr/bin/env python3
"""Write docs/protocol.md from configs/can.yaml, so the document cannot drift from the layout.

    python tools/gen_protocol_doc.py            # rewrite docs/protocol.md
    python tools/gen_protocol_doc.py --check    # exit 1 if docs/protocol.md is stale
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import struct  # noqa: E402

from rig.drivers.profiles.rig_nodes.protocol import load_layout  # noqa: E402

HEADER = """# CAN protocol of the rig

Generated from `configs/can.yaml` by `python tools/gen_protocol_doc.py` — edit the YAML, not
this file. Both `drivers/` (the rig) and `sim_device/` (the simulated nodes) build their
codecs from that same file (`drivers/profiles/rig_nodes/protocol.py`), so this table is what goes on the wire.

Conventions: CANopen (CiA 301) — NMT 0x000, SYNC 0x080, EMCY 0x080 + node, TPDO1
0x180 + node, RPDO1 0x200 + node, heartbeat 0x700 + node; 11-bit identifiers; every
multi-byte field **{byte_order}-endian**; bit rate {bitrate} bit/s on a real bus.

Nodes: master (the rig) 0x{master:02X}, encoder 0x{encoder:02X}, amplifier 0x{amplifier:02X}.
Every node sends its heartbeat every {hb} ms. The amplifier drops its output to 0 V and
sends EMCY 0x8130 when it has seen neither SYNC nor the master's heartbeat for
{timeout} ms (CANopen consumer-heartbeat style). The encoder has {cpr} counts per
revolution ({deg:.2f}° per count). The SYNC counter runs 1..{overflow}.

One control tick: the rig sends `sync`; the encoder answers `encoder_position` with the
angle sampled at the SYNC and the SYNC's counter; the simulated device then sends
`sim_truth`; the amplifier sends `amplifier_status`; the rig computes and sends
`amplifier_command`, which the amplifier holds until the next command.
"""


SEMANTICS = """## What a device must do (profile `rig_nodes`)

Everything below is what the simulated device (`sim_device/device.py`) does and what the rig
(`drivers/profiles/rig_nodes/profile.py`, `rig/control/safety.py`) relies on; a device written from this
section alone must give the same lockstep numbers bit for bit.

**Angle, sign, zero, quantiser.** The physical frame, for every profile: positive θ is the
direction in which a positive armature voltage turns the pendulum (eq. 8's sign: θ̈ =
−(b/J + Ki·Kb/(J·Ra))·θ̇ − (m·g·l/(2J))·θ + (Ki/(J·Ra))·V). `encoder_position.position` is the
pendulum angle from the hanging equilibrium in counts, {cpr} per revolution, as the encoder
counts it; the rig's angle is θ = `encoder.direction` × count × 2π/{cpr} (rig.yaml, 1 or −1,
default 1: a normally mounted encoder counts up as θ grows). Motor wiring and encoder mounting
are arbitrary on a bench: the bring-up direction check (control.yaml `direction_check`, `rig probe
--direction`) finds out, before the first control tick, whether a positive voltage makes θ grow,
and refuses the run if not ("polarity reversed: …; set encoder.direction: -1"). The simulator's
`encoder_mounting` (sim.yaml: normal, reversed = the negated count of the normal mounting,
detached) sets how its encoder sits on the shaft. Counts = floor(θ / (2π/{cpr})) by default — an incremental encoder counts
edges, so −0.5 count reads −1 — or round() with `quantiser: round` in sim.yaml (the rig's
`sensing.encoder_quantiser` must say the same). The zero is the hanging position at power-up;
an NMT reset does not move it (the pendulum keeps its angle; only communication restarts).

**One tick, in this order.** The rig sends `sync` (counter 1..{overflow}, then 1 again). The
encoder samples the angle at SYNC reception and answers `encoder_position` with that SYNC's
counter; a simulated device then sends `sim_truth` (true angle and velocity at the same
instant), then the amplifier sends `amplifier_status`. The rig waits for the encoder answer
at most `loop.encoder_timeout` (0.6 ms, real clock) after the SYNC; an answer with another
counter is *late* (counted stale, never used). The rig then sends `amplifier_command`.

**Lockstep (`--clock sim`).** Simulated time moves only with SYNC: the first SYNC samples
t = 0, and SYNC n (counting from the first, by counter steps, so a lost SYNC still advances
time) samples t = n·T. The command received after SYNC k is held over [kT, (k+1)T]: the plant
integrates under it from the sample instant. Heartbeats run on simulated time. The watchdog
does not apply (silence cannot be measured when time only moves with SYNC).

**Command and status.** `amplifier_command.controlword`: any word with bits 0–3 all set
(0x000F) enables operation and applies the voltage (saturated to the amplifier's rail,
12 V); 0x0006 shutdown outputs 0 V; bit 7 (0x0080) is fault reset: it clears a latched fault
(EMCY 0x0000 follows) and leaves the output disabled. Commands take effect only in NMT
operational. `amplifier_status` at SYNC k reports what was applied during tick k−1:
`statusword` bit 0 ready, bit 1 operation enabled, bit 3 fault, bit 7 warning, bit 11 voltage
limit active (applied ≠ commanded because of the rail); every other bit is reserved and must
be 0 — the rig counts a status with a reserved bit set as a malformed frame. `current` is
derived, not measured: (V_applied − Kb·ω)/Ra with the inductance neglected, as eq. 8 does.
`voltage` is the voltage actually applied.

**What the rig requires of the drive** (each a stop with exit 1 and one line): bit 1 set from
the first status (SYNC 0) on and never cleared during the run; bit 3 never set; the reported
`voltage` within `safety.applied_tolerance` (0.05 V) of the command of the tick before, except
while bit 11 is set, for at most `safety.applied_mismatch_ticks` (10) statuses in a row; a
status at least every `safety.drive_silent_ticks` (20) ticks; no EMCY other than 0x0000.

**NMT and PDOs.** After power-up and after NMT reset node / reset communication (0x81, 0x82)
each node sends its boot-up heartbeat (state 0x00) and is pre-operational: it answers no
SYNC, sends no PDO and applies no command until NMT start (0x01). NMT stop (0x02) silences
the PDOs and disables the output. Heartbeats (state byte) go out every {hb} ms in every state.

**Watchdog (real clock only).** It arms when the amplifier is operational, enabled and not
faulted and has seen at least one SYNC or master heartbeat. Every SYNC and every
`master_heartbeat` re-arms it. When neither came for {timeout} ms the amplifier outputs 0 V,
latches the fault (statusword bit 3, bit 1 cleared) and sends EMCY 0x8130 with error register
0x01 (generic error); only a fault reset clears it. The rig's 1 kHz SYNC keeps it alive; the
master heartbeat alone (every {hb} ms) cannot keep a {timeout} ms timeout alive, so a rig
that stops sending SYNC is cut off within {timeout} ms. EMCY error register: 0x01 while a
fault is active, 0x00 with the error-reset EMCY (code 0x0000).

**Not on a real rig.** `sim_truth` comes from the simulator only; the rig records it when it
arrives (after the encoder answer it belongs to) and never waits for it.
"""


def render() -> str:
    lay = load_layout()
    s = lay.spec
    out = [HEADER.format(byte_order=s.byte_order, bitrate=s.bitrate, master=s.nodes.master,
                         encoder=s.nodes.encoder, amplifier=s.nodes.amplifier, hb=s.heartbeat_period_ms,
                         timeout=s.amplifier_master_timeout_ms, cpr=s.encoder_counts_per_rev,
                         deg=360.0 / s.encoder_counts_per_rev, overflow=s.sync_counter_overflow)]
    out.append(SEMANTICS.format(cpr=s.encoder_counts_per_rev, overflow=s.sync_counter_overflow,
                                hb=s.heartbeat_period_ms, timeout=s.amplifier_master_timeout_ms))
    out.append("## Frames\n")
    out.append("| frame | COB-ID | DLC | sender | when |\n|---|---|---|---|---|")
    for name, codec in lay.codecs.items():
        out.append(f"| `{name}` | 0x{codec.cob_id:03X} | {codec.dlc} | {codec.spec.sender} | {codec.spec.when} |")
    out.append("")
    for name, codec in lay.codecs.items():
        out.append(f"### `{name}` — 0x{codec.cob_id:03X}, {codec.dlc} bytes\n")
        out.append("| bytes | field | type | scaling | unit | meaning |\n|---|---|---|---|---|---|")
        offset = 0
        for f in codec.spec.fields:
            size = struct.calcsize("<" + f.struct_code)
            rng = f"{offset}" if size == 1 else f"{offset}–{offset + size - 1}"
            scale = "raw" if f.scale == 1.0 else f"{f.scale:g} {f.unit}/bit"
            out.append(f"| {rng} | `{f.name}` | {f.type} | {scale} | {f.unit} | {f.doc} |")
            offset += size
        out.append("")
    return "\n".join(out) + "\n" + render_cia402()


CIA402_TEXT = """
# Profile `cia402`: a CiA 402 drive and a CiA 406 encoder (`--hardware cia402`)

Generated from `configs/cia402.yaml` and the EDS files it names ({drive_eds}, {enc_eds}).
Standard CANopen (CiA 301 communication, CiA 402 drive, CiA 406 encoder): nothing private on
the wire but the simulator's `sim_truth` frame (0x{truth:03X}, a real rig never sends it). The
rig is the NMT master and SYNC producer, node 0x{master:02X}; drive node 0x{drive:02X}, encoder
node 0x{enc:02X}; {bitrate} bit/s. Multi-byte values little-endian, 11-bit identifiers.

## Bring-up (what the rig does, in order)

Over SDO (client 0x600 + node → server 0x580 + node, expedited transfers only: every object
below fits 4 bytes). Each SDO answer is awaited {sdo_t:g} s, {sdo_n} tries (`sdo_timeout_s`,
`sdo_retries`). Any abort or missing answer below is a stop with one line (exit 1), except the
PDO-mapping writes, which a fixed-mapping device may refuse: the rig then reads the maps back
and uses what the device holds.

1. NMT reset communication (0x000: `82 00`). Each node answers with its boot-up (0x700 + node,
   one byte `00`), then is pre-operational. The rig collects boot-ups from the moment it sends
   the reset; both must arrive within `loop.startup_timeout`.
2. 0x1000 device type: low 16 bits 0x0192 (CiA 402) on the drive, 0x0196 (CiA 406) on the encoder.
   A pinned identity (`drive.identity` / `encoder.identity`: `vendor`, `product`) is read from
   0x1018 sub 1 / sub 2 and must match: else one line naming node, expected and found, exit 1.
3. Encoder: 0x6001 (measuring units per revolution) must equal `encoder.counts_per_rev`
   ({cpr}); 0x6002 total measuring range, 0x6000 bit 0 (code sequence: reported,
   not applied) are read. The zero
   (the count at θ = 0), by `encoder.zero`: `rest` (default) reads 0x6004 until it has not
   changed for 0.5 s — in lockstep sending 10 SYNCs between reads, so the watch runs on
   simulated time — and takes that count; `preset` reads 0x6003. The summary says which, and
   the count. (A session recorded before `encoder.zero` existed reruns with `preset`.)
4. 0x1017 producer heartbeat: drive {drive_hb} ms, encoder {enc_hb} ms.
5. Drive 0x1016 sub 1 consumer heartbeat = (master node << 16) | T_ms =
   0x{consumer:08X} (T = {consumer_ms} ms > 1.5 × the master's {master_hb} ms heartbeat), and
   0x6007 abort connection option = {abort} (1 fault, 2 disable voltage, 3 quick stop).
   Both are required (the drive's own reaction to a lost master rests on them): a drive EDS
   without either is refused before any SDO transfer, one line naming node, object and file,
   unless `drive.safety_opt_out: {{reason: "..."}}` states why (an empty reason is refused);
   the opt-out and its reason are printed in the summary and recorded (event `safety_opt_out`).
6. 0x6060 modes of operation = {mode} ({mode_name}); 0x6061 must then read the same value.
   {mode_extra}
7. PDO maps, each by: COB-ID sub 1 with bit 31 set (PDO invalid), transmission type sub 2,
   mapping sub 0 = 0, entries sub 1..n, sub 0 = n, COB-ID without bit 31. The PDO used is the
   one whose EDS default mapping carries the key object (a valid one first), with the EDS's
   COB-ID; every other PDO of that kind on the node is set invalid. Then every map is read
   back (comm. sub 1, 2, mapping sub 0..n) and the rig uses what the device holds:

| PDO | key object | entries the rig writes | transmission type |
|---|---|---|---|
| encoder TPDO | 0x6004 | 0x6004:00 position value, UNSIGNED32 | 1 (every SYNC) |
| drive RPDO | 0x6040 | 0x6040:00 controlword UNSIGNED16, {cmd_obj} | {rpdo} ({rpdo_text}) |
| drive TPDO | 0x6041 | 0x6041:00 statusword UNSIGNED16, {act_obj} | 1 (every SYNC) |

   The read-back must hold these objects byte-aligned (any order, any other entries), the
   two TPDOs with transmission type 1; else a one-line stop names what the PDO holds.
   The shipped EDS files give: {shipped_maps}.
8. NMT start (0x000: `01 00`); the master heartbeat (0x{master_hb_id:03X}, `05`) starts: on the
   embedded simulated device one now and then on simulated ticks in lockstep (wall time on the
   real clock); on any other bus (`--iface`) the bus sends it itself every {master_hb} ms of wall
   time (python-can `send_periodic`: the kernel's broadcast manager on SocketCAN), in lockstep
   too, as well as on simulated ticks in lockstep (for a device counting simulated time).
9. The CiA 402 state machine, walked over SDO (write 0x6040, read 0x6041) until the drive
   reports operation enabled, within `loop.startup_timeout`; otherwise one line naming the
   state it stays in, exit 1. Then the first RPDO (controlword 0x000F, command 0).

## CiA 402 states and controlword

The state is decoded from the statusword with the standard masks (bits 0–3, 5, 6); bits 4
(voltage enabled), 7 (warning), 9 (remote), 10 (target reached), 11 (internal limit active)
and the manufacturer bits 8, 14, 15 are allowed in every state — no statusword bit makes a
status malformed in this profile.

| state | statusword mask → value | the rig sends |
|---|---|---|
{states}

Transitions the drive must honour (the standard's table; anything else leaves the state
unchanged, so a skipped "shutdown" — 0x000F in switch on disabled — is refused, while 0x000F in
ready to switch on is the legal combined transition 3+4):

| from | controlword command | to | transition |
|---|---|---|---|
{transitions}

Fault reset is the rising edge of controlword bit 7 (0x0000 then 0x0080; transition 15), sent
at bring-up when `drive.fault_reset` is on. During the run the rig requires operation enabled
in every drive TPDO (else it stops: "drive left operation enabled"), and stops on fault or
fault reaction active, naming the last EMCY.

## Per tick (1 kHz)

| frame | COB-ID | from | content |
|---|---|---|---|
| SYNC | 0x{sync:03X} | rig | 1 byte counter 1..{overflow} (0x1019 style) |
| master heartbeat | 0x{master_hb_id:03X} | rig | `05`, every {master_hb} ms (every {hb_ticks} SYNCs at the default 1 ms period) |
| encoder TPDO | read back (shipped 0x{enc_cob:03X}) | encoder | position 0x6004 sampled at the SYNC |
| sim_truth | 0x{truth:03X} | simulator only | f32 true angle, f32 velocity, right after the position |
| drive TPDO | read back (shipped 0x{st_cob:03X}) | drive | statusword, {act_short}, sampled at the SYNC |
| drive RPDO | read back (shipped 0x{rp_cob:03X}) | rig | controlword 0x000F, command of this tick |

* PDOs flow only in NMT operational; SDO is served in pre-operational and operational, not
  in stopped. TPDOs are triggered by SYNC only (transmission type 1).
* The drive TPDO sent at SYNC k reports the command applied since SYNC k: the command of
  tick k − 1. The rig compares it with that command (`safety.applied_tolerance`,
  `safety.applied_mismatch_ticks`), skipping statuses with bit 11 (internal limit active).
* Position: 0x6004 is UNSIGNED32 modulo 0x6002. The rig's signed count is
  d = (raw − preset) mod range, minus range if d > range/2; angle θ = `encoder.direction` × d ×
  2π / {cpr} rad, 0 at the hanging equilibrium (where the encoder reports the preset), positive
  where a positive voltage turns the pendulum. 0x6000 bit 0 (code sequence: clear, counts increase
  clockwise; set, counter-clockwise) is read and reported (bring-up summary, session, `rig
  probe`), never applied: reversing it on the device is how a lab reverses an encoder, and the
  rig must see the reversal (the direction check then asks for `encoder.direction: -1`). The
  simulated encoder is mounted so that θ growing turns its shaft clockwise as it sees it
  (`encoder_mounting: normal`; reversed: counter-clockwise; detached: not at all), so with the
  shipped EDS (bit clear) it reports raw = (preset + floor(θ / resolution)) mod range, with the
  bit set (preset − floor(θ / resolution)) mod range (floor, like the default profile's
  quantiser), at power-up θ = `initial_angle`.
* Command: {cmd_text}
* Answers are matched to SYNCs without a counter echo. Lockstep (`--clock sim`): the first
  position after SYNC k answers SYNC k (one answer per SYNC, in order); positions arriving
  between ticks are stale. Real clock: an answer is on time if its receive timestamp is not
  before the moment the rig sent SYNC k and it arrives within `loop.encoder_timeout`; both on
  the host's time.time() clock, the base of python-can's and SocketCAN's receive timestamps.
* Lockstep semantics (the simulator): SYNC k is simulated time k·T (the first SYNC samples
  t = 0, later SYNCs advance by the counter's step × T); the command received in tick k is
  held over [kT, (k+1)T] with RPDO type 255, over [(k+1)T, (k+2)T] with type 1 (applied at
  the next SYNC: one period more delay). Heartbeats and the 0x1016 consumer run on simulated
  time in lockstep, on the wall clock otherwise; sim.yaml `master_heartbeat_clock: wall` makes
  the simulated drive's consumer count wall time in any clock, as a real drive's does, and
  `sync_delay_s` makes the simulated device spend that much wall time on each SYNC (a slow host).

## Heartbeat consumer, abort option, lost SYNC

The drive arms its consumer at the first master heartbeat after 0x1016 is written; with no
master heartbeat for T ({consumer_ms} ms) it sends EMCY 0x8130 (error register 0x11) on
0x{drive_emcy:03X} and reacts by 0x6007: 1 → fault, 2 → disable voltage (switch on disabled),
3 → quick stop; the output is 0 V in all three. It stays so until the rig walks it again.
A killed rig is thus stopped by the drive itself within T. The master's heartbeat period
must be well below T: a 100 ms heartbeat cannot guard 20 ms. 0x1016 watches heartbeats, not
SYNC. On the embedded device the rig's heartbeat is sent from its tick, so a rig that stops
ticking stops both. On an external bus the bus sends it (the kernel's broadcast manager on
SocketCAN, python-can's thread elsewhere), so a slow tick or a lockstep run slower than real time
never starves a real drive's consumer; it stops when the rig's stop sequence stops it, or with
the process (the kernel drops a closed socket's broadcast jobs). A rig process alive but stuck
outside its loop would keep it going: the drive's consumer then guards the process, not the
loop. A lost SYNC with heartbeats still flowing is caught by the rig (no encoder answer:
`loop.max_missed_in_row`, no drive status: `safety.drive_silent_ticks`). 0x1006 (SYNC cycle
period) belongs to the SYNC producer, the rig (its `loop.period`); the rig does not write it
to the nodes. Drives in a cyclic mode take the interpolation period 0x60C2.

## At stop

Drive RPDO with controlword 0x0006 (shutdown) and command 0 (followed by a SYNC when the RPDO
is synchronous, so it takes effect), NMT stop (`02 00`), the master's heartbeat `04`.

## Objects of the shipped EDS files

{objects}
"""


def render_cia402() -> str:
    """The cia402 profile's section, from configs/cia402.yaml and its EDS files."""
    import canopen

    from rig.configs import CONFIG_DIR
    from rig.drivers.profiles.cia402 import state as sm
    from rig.drivers.profiles.cia402.config import load_cia402

    cfg = load_cia402(Path(CONFIG_DIR) / "cia402.yaml")
    d, e = cfg.drive, cfg.encoder
    torque = d.operation == "torque"
    vm = d.voltage
    ods = {"drive": canopen.import_od(str(cfg.eds_path(d.eds)), d.node),
           "encoder": canopen.import_od(str(cfg.eds_path(e.eds)), e.node)}

    def obj(ref):
        return f"0x{ref.index:04X}:{ref.subindex:02X} {ref.type} × {ref.scale:g} V"

    def cob(od, comm, key):
        for n in range(4):
            if comm + n in od and any((od[comm + 0x200 + n][s].default >> 16) == key
                                      for s in range(1, od[comm + 0x200 + n][0].default + 1)):
                return od[comm + n][1].default & 0x7FF
        return od[comm][1].default & 0x7FF
    enc_cob, st_cob, rp_cob = cob(ods["encoder"], 0x1800, 0x6004), cob(ods["drive"], 0x1800, 0x6041), \
        cob(ods["drive"], 0x1400, 0x6040)
    states = "\n".join(
        f"| {state} | 0x{mask:02X} → 0x{value:02X} | "
        f"{'0x%04X (%s)' % (sm.CONTROLWORD[sm.WALK[state]], sm.WALK[state]) if sm.WALK.get(state) else ('fault reset' if state == sm.FAULT else '— (wait)' if state != sm.OPERATION_ENABLED else '0x000F in every RPDO')} |"
        for mask, value, state in sm.STATUS_DECODE)
    transitions = "\n".join(f"| {a} | {c} (0x{sm.CONTROLWORD[c]:04X}) | {b} | {n} |"
                             for (a, c), (b, n) in sm.TRANSITIONS.items())
    rows = []
    for name, od in ods.items():
        rows.append(f"### {name} (node 0x{(d.node if name == 'drive' else e.node):02X})\n")
        rows.append("| index:sub | name | type | access | default | PDO |\n|---|---|---|---|---|---|")
        for o in od.values():
            subs = [o] if isinstance(o, canopen.objectdictionary.ODVariable) else list(o.values())
            for v in subs:
                dflt = v.default if not isinstance(v.default, int) else (f"0x{v.default:X}" if v.default > 9 else v.default)
                rows.append(f"| 0x{v.index:04X}:{v.subindex:02X} | {v.name} | "
                            f"{_type_name(v.data_type)} | "
                            f"{v.access_type} | {dflt} | {'yes' if v.pdo_mappable else ''} |")
        rows.append("")
    if torque:
        cmd_text = ("cyclic synchronous torque: target torque 0x6071 (INTEGER16, per-mille of the rated torque "
                    "0x6076 in mN·m) = Ki·(V − Kb·ω̂)/Ra for the control law's voltage V, ω̂ the rig's backward "
                    "difference of its last two samples; torque actual 0x6077 is reported back as the "
                    "V-equivalent τ·Ra/Ki + Kb·ω̂.")
    else:
        cmd_text = (f"voltage mode {vm.mode}: {obj(vm.command)} = round(V / {vm.command.scale:g}), saturated to the "
                    f"type's range; the drive clamps to its rail and sets statusword bit 11 while it does; it reports "
                    f"{obj(vm.actual)}.")
    return CIA402_TEXT.format(
        drive_eds=f"`configs/{d.eds}`", enc_eds=f"`configs/{e.eds}`", truth=cfg.sim_truth_cob_id,
        master=cfg.master_node, drive=d.node, enc=e.node, bitrate=cfg.bitrate, sdo_t=cfg.sdo_timeout_s,
        sdo_n=cfg.sdo_retries, cpr=e.counts_per_rev, drive_hb=d.heartbeat_ms, enc_hb=e.heartbeat_ms,
        consumer=(cfg.master_node << 16) | d.consumer_timeout_ms, consumer_ms=d.consumer_timeout_ms,
        master_hb=cfg.master_heartbeat_ms, abort=d.abort_option,
        mode=d.torque.mode if torque else vm.mode,
        mode_name="cyclic synchronous torque" if torque else "the manufacturer-specific voltage mode",
        mode_extra=("Cyclic synchronous torque (10) also reads 0x6076 rated torque and writes 0x60C2 interpolation "
                    "period (sub 1 value, sub 2 index −3: ms) = `drive.torque.interpolation_period_ms` or "
                    "loop.period." + (" (Shipped: voltage mode.)" if not torque else "")),
        cmd_obj=("0x6071:00 target torque INTEGER16" if torque else obj(vm.command)),
        act_obj=("0x6077:00 torque actual INTEGER16" if torque else obj(vm.actual)),
        act_short=("torque actual" if torque else "voltage actual"),
        rpdo=d.rpdo_transmission,
        rpdo_text="asynchronous: applied on reception" if d.rpdo_transmission == 255 else "synchronous: applied at the next SYNC",
        shipped_maps=(f"encoder TPDO1 0x{enc_cob:03X} (fixed mapping: the writes are refused), drive RPDO1 "
                      f"0x{rp_cob:03X}, drive TPDO1 0x{st_cob:03X}"),
        master_hb_id=0x700 + cfg.master_node, states=states, transitions=transitions, sync=cfg.sync_cob_id,
        overflow=cfg.sync_counter_overflow, hb_ticks=cfg.master_heartbeat_ms, enc_cob=enc_cob, st_cob=st_cob,
        rp_cob=rp_cob, cmd_text=cmd_text, drive_emcy=0x80 + d.node, objects="\n".join(rows))


def _type_name(code: int) -> str:
    return {0x1: "BOOLEAN", 0x2: "INTEGER8", 0x3: "INTEGER16", 0x4: "INTEGER32", 0x5: "UNSIGNED8",
            0x6: "UNSIGNED16", 0x7: "UNSIGNED32", 0x9: "VISIBLE_STRING"}.get(code, f"0x{code:04X}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args()
    path = ROOT / "docs" / "protocol.md"
    text = render()
    if args.check:
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            print(f"{path} is stale: run python tools/gen_protocol_doc.py", file=sys.stderr)
            return 1
        return 0
    path.parent.mkdir(exist_ok=True)
    path.write_text(text, encoding="utf-8")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
