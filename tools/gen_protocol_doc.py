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


def render() -> str:
    lay = load_layout()
    s = lay.spec
    out = [HEADER.format(byte_order=s.byte_order, bitrate=s.bitrate, master=s.nodes.master,
                         encoder=s.nodes.encoder, amplifier=s.nodes.amplifier, hb=s.heartbeat_period_ms,
                         timeout=s.amplifier_master_timeout_ms, cpr=s.encoder_counts_per_rev,
                         deg=360.0 / s.encoder_counts_per_rev, overflow=s.sync_counter_overflow)]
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
