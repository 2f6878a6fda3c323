"""``rig probe`` for the rig_nodes profile: the layout's nodes have no SDO server.

They are listed from what the scan heard (boot-up, heartbeat), and the layout's frames are
checked with one SYNC: the encoder's position and the amplifier's status must answer it, each
with the length can.yaml gives. A node answers SYNC only when operational (CiA 301), so a node
heard in pre-operational (booted, not yet started: `rig run` starts it) is reported as such and
its answers are not required. One SYNC is the only frame sent; no NMT command, no command frame.
"""
from __future__ import annotations

import can

from rig.drivers.canopen_ids import STATE_OPERATIONAL
from rig.drivers.profiles.rig_nodes.protocol import CanLayout
from rig.drivers.scan import Listener, NodeRow, ProfileReport, Scanner, listen

ANSWER_WAIT_S = 0.1     # how long the answers to the one SYNC are waited for (a real bus)


def probe(scanner: Scanner, listener: Listener, rows: dict[int, NodeRow], layout: CanLayout) -> ProfileReport:
    report = ProfileReport("rig_nodes")
    bus = scanner.link.bus
    listener.frames.clear()
    sync = layout.sync
    bus.send(can.Message(arbitration_id=sync.cob_id, is_extended_id=False, data=bytes((1,))))
    listen(bus, ANSWER_WAIT_S, listener)
    got = {}
    for msg in listener.frames:
        got.setdefault(msg.arbitration_id, msg)
    file = layout.source
    for role, frame in (("encoder", "encoder_position"), ("amplifier", "amplifier_status")):
        node = getattr(layout.nodes, role)
        codec = layout.codecs[frame]
        heard = listener.heard.get(node)
        answer = got.get(codec.cob_id)
        state = None if heard is None else heard.state
        where = f"{role} (node 0x{node:02X})"
        if answer is not None:
            if len(answer.data) != codec.dlc:
                report.blockers.append(f"{where}: its {frame} (0x{codec.cob_id:03X}) has {len(answer.data)} bytes, "
                                       f"{file} says {codec.dlc}: make {frame}.fields match the device")
            else:
                report.checks.append(f"{where}: {frame} (0x{codec.cob_id:03X}, {codec.dlc} bytes) answers SYNC")
        elif heard is None:
            report.blockers.append(f"{where}: no boot-up, heartbeat or {frame} heard: is it on this bus, at node-ID "
                                   f"0x{node:02X} ({file} nodes.{role}), at {layout.spec.bitrate} bit/s?")
        elif state == STATE_OPERATIONAL:
            report.blockers.append(f"{where}: operational, but no {frame} (0x{codec.cob_id:03X}) answered the SYNC "
                                   f"(0x{sync.cob_id:03X}): check {file} frames.{frame}.cob_id and frames.sync.cob_id")
        else:
            report.notes.append(f"{where}: heard in {'pre-operational' if state in (0, 0x7F) else f'state 0x{state:02X}'}"
                                f"; it answers SYNC once started (rig run sends NMT start), so {frame} is not checked")
    report.notes.append("not checked read-only: the direction of the encoder against the motor; "
                        "`rig probe --direction` runs the bring-up direction check (it moves the pendulum)")
    return report
