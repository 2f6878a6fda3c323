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

from rig.drivers.protocol import load_layout  # noqa: E402

HEADER = """# CAN protocol of the rig

Generated from `configs/can.yaml` by `python tools/gen_protocol_doc.py` — edit the YAML, not
this file. Both `drivers/` (the rig) and `sim_device/` (the simulated nodes) build their
codecs from that same file (`drivers/protocol.py`), so this table is what goes on the wire.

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
(`drivers/profiles/rig_nodes.py`, `rig/safety.py`) relies on; a device written from this
section alone must give the same lockstep numbers bit for bit.

**Angle, sign, zero, quantiser.** `encoder_position.position` is the pendulum angle from the
hanging equilibrium in counts, {cpr} per revolution, positive counter-clockwise. A positive
armature voltage drives the angle positive (eq. 8: θ̈ = −(b/J + Ki·Kb/(J·Ra))·θ̇ − (m·g·l/(2J))·θ
+ (Ki/(J·Ra))·V). Counts = floor(θ / (2π/{cpr})) by default — an incremental encoder counts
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
    return "\n".join(out)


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
