"""``rig probe`` for the cia402 profile: the configured drive and encoder, read-only.

For each configured node: its device type, every object the bring-up uses (needs.py) — in
the EDS or not, the device's answer, its access — and every PDO as the device holds it now
(communication and mapping parameters read over SDO). Only SDO uploads: nothing is written,
no NMT command is sent, so a running bench is not disturbed. The blockers are what the
bring-up would refuse (profile.System.configure), each with its fix.
"""
from __future__ import annotations

from canopen import objectdictionary as odt

from rig.config_io.strict_yaml import ConfigError
from rig.drivers.eds import has_object, load_od
from rig.drivers.profiles.cia402.cia406 import OPERATING_ABSENT, default_range, range_absent
from rig.drivers.profiles.cia402.config import Cia402Config
from rig.drivers.profiles.cia402.needs import needs, node_of
from rig.drivers.scan import Listener, NodeRow, ObjectRow, ProfileReport, Reading, Scanner

WANT = {"drive": 402, "encoder": 406}
PDO_KINDS = (("RPDO", 0x1400, 0x1600), ("TPDO", 0x1800, 0x1A00))


def _var(od: odt.ObjectDictionary, index: int, sub: int) -> odt.ODVariable | None:
    if not has_object(od, index, sub):
        return None
    obj = od[index]
    return obj if isinstance(obj, odt.ODVariable) else obj[sub]


def _pdos(scanner: Scanner, role: str, node: int, od: odt.ObjectDictionary) -> list[dict]:
    """Every PDO the EDS declares, as the device holds it (COB-ID, validity, trans type, entries)."""
    out = []
    for kind, comm, mapping in PDO_KINDS:
        for n in range(512):
            if not has_object(od, comm + n, 1):
                continue
            cob = scanner.upload(node, comm + n, 1)
            trans = scanner.upload(node, comm + n, 2) if has_object(od, comm + n, 2) else Reading(error="not in EDS")
            count = scanner.upload(node, mapping + n, 0) if has_object(od, mapping + n, 0) else Reading(error="not in EDS")
            entries = []
            if count.ok and isinstance(count.value, int):
                for sub in range(1, min(count.value, 64) + 1):
                    e = scanner.upload(node, mapping + n, sub)
                    entries.append(f"0x{e.value >> 16:04X}:{(e.value >> 8) & 0xFF:02X}/{e.value & 0xFF}"
                                   if e.ok and isinstance(e.value, int) else e.shown())
            valid = None if not (cob.ok and isinstance(cob.value, int)) else not cob.value & 0x80000000
            out.append({"node": role, "pdo": f"{kind}{n + 1}", "cob_id": cob.value & 0x7FF if valid is not None else None,
                        "valid": valid, "trans": trans.value, "entries": entries,
                        "error": next((r.error for r in (cob, trans, count) if not r.ok), None)})
    return out


def probe(scanner: Scanner, listener: Listener, rows: dict[int, NodeRow], cfg: Cia402Config) -> ProfileReport:
    """The configured nodes of ``cfg`` as found; ``rows`` is the scan's, by node-ID."""
    report = ProfileReport("cia402")
    ods, answering = {}, {}
    for role in ("drive", "encoder"):
        node, eds = node_of(cfg, role)
        path = cfg.eds_path(eds)
        try:
            ods[role] = load_od(path, node)
        except ConfigError as exc:
            report.blockers.append(f"{role} (node 0x{node:02X}): {exc}: give cia402.yaml {role}.eds a file canopen can read")
            continue
        scanner.node(node, str(path))
        row = rows.get(node)
        dtype = row.device_type if row is not None else scanner.upload(node, 0x1000)
        if not dtype.ok:
            report.blockers.append(f"{role} (node 0x{node:02X}): no answer to SDO 0x1000 ({dtype.error}): is it on this "
                                   f"bus, at node-ID 0x{node:02X} (cia402.yaml {role}.node) and {cfg.bitrate} bit/s?")
            continue
        answering[role] = True
        profile = dtype.value & 0xFFFF if isinstance(dtype.value, int) else None
        if profile != WANT[role]:
            report.blockers.append(f"{role} (node 0x{node:02X}): device type 0x1000 = {dtype.shown()} is not a CiA "
                                   f"{WANT[role]} device: set cia402.yaml {role}.node to the node-ID of the {role}")
            answering[role] = False
    values: dict[tuple[str, int], int] = {}
    identity: dict[tuple[str, int], int] = {}
    for need in needs(cfg):
        od = ods.get(need.role)
        if od is None:
            continue
        node, eds = node_of(cfg, need.role)
        var = _var(od, need.index, need.sub)
        row = ObjectRow(need.role, node, need.index, need.sub, need.use, need.required,
                        name=var.name if var is not None else "", in_eds=var is not None,
                        access=var.access_type if var is not None else "")
        if not answering.get(need.role):
            row.reading = Reading(error="node not answering")
        elif var is not None and var.access_type == "wo":
            row.reading = Reading(error="write-only: not read")
        else:
            row.reading = scanner.upload(node, need.index, need.sub, var=var)
        report.objects.append(row)
        if row.reading.ok and isinstance(row.reading.value, int):
            values[(need.role, need.index)] = row.reading.value
            if need.index == 0x1018:
                identity[(need.role, need.sub)] = row.reading.value
        where = f"{need.role} (node 0x{node:02X}) {need.label}"
        if need.required and var is None:
            report.blockers.append(f"{where} is not in {cfg.eds_path(eds)}: the bring-up needs it ({need.why}); "
                                   f"use the vendor's EDS/DCF that declares it")
        elif need.required and answering.get(need.role) and not row.reading.ok and \
                row.reading.error != "write-only: not read":
            report.blockers.append(f"{where}: the device does not answer it ({row.reading.error}) although the EDS "
                                   f"declares it: the bring-up needs it ({need.why})")
    for role in ("drive", "encoder"):
        ident = cfg.drive.identity if role == "drive" else cfg.encoder.identity
        node, _ = node_of(cfg, role)
        for sub, key in ((1, "vendor"), (2, "product")):
            want, found = getattr(ident, key), identity.get((role, sub))
            if want is not None and found is not None and found != want:
                report.blockers.append(f"{role} (node 0x{node:02X}) identity 0x1018:{sub:02X} {key}: expected "
                                       f"0x{want:08X} (cia402.yaml {role}.identity.{key}), found 0x{found:08X}: "
                                       f"not the device this config was written for; check the node-ID or the pin")
    if cfg.drive.safety_opt_out is not None:
        report.notes.append(f"drive.safety_opt_out (reason: {cfg.drive.safety_opt_out.reason}): an absent "
                            f"0x1016/0x6007 is accepted")
    report.notes.append("encoder zero: " + ("rest (θ = 0 is the count with the pendulum still at bring-up)"
                                            if cfg.encoder.zero == "rest" else "preset (θ = 0 at 0x6003)"))
    cpr = values.get(("encoder", 0x6001))
    if cpr is not None and cpr != cfg.encoder.counts_per_rev:
        report.blockers.append(f"encoder (node 0x{cfg.encoder.node:02X}) 0x6001 = {cpr} measuring units per revolution: "
                               f"set cia402.yaml encoder.counts_per_rev: {cpr}")
    enc_od = ods.get("encoder")
    if enc_od is not None and answering.get("encoder") and not has_object(enc_od, 0x6002):
        dtype = values.get(("encoder", 0x1000), 0)
        _, why = default_range(dtype, values.get(("encoder", 0x6000), 0), cpr,
                               values.get(("encoder", 0x6501)), values.get(("encoder", 0x6502)))
        report.notes.append(f"bring-up default: {range_absent(dtype, why)}")
    if enc_od is not None and answering.get("encoder") and not has_object(enc_od, 0x6000):
        report.notes.append(f"bring-up default: {OPERATING_ABSENT}")
    for role, od in ods.items():
        node, _ = node_of(cfg, role)
        if answering.get(role):
            pdos = _pdos(scanner, role, node, od)
            report.pdos += pdos
            for kind in ("RPDO", "TPDO"):
                if role == "encoder" and kind == "RPDO":
                    continue
                if not any(p["pdo"].startswith(kind) for p in pdos):
                    report.blockers.append(f"{role} (node 0x{node:02X}): its EDS declares no {kind}: the rig maps "
                                           f"its {'command' if kind == 'RPDO' else 'answers'} into one")
    if values.get(("drive", 0x607E)) is not None:
        report.notes.append(f"drive 0x607E polarity = 0x{values[('drive', 0x607E)]:02X} (reported, not changed)")
    if ("encoder", 0x6000) in values:
        report.notes.append(f"encoder 0x6000 code sequence bit = {values[('encoder', 0x6000)] & 1} (counts increase "
                            f"{'counter-clockwise' if values[('encoder', 0x6000)] & 1 else 'clockwise'}; reported, not applied: "
                            f"the angle's sign is rig.yaml encoder.direction)")
    report.notes.append("not checked read-only: the direction of the encoder against the motor; "
                        "`rig probe --direction` runs the bring-up direction check (it moves the pendulum)")
    if not report.blockers:
        report.checks.append("drive and encoder answer SDO with the device types the profile drives; every "
                             "required object is in the EDS and answered")
    return report
