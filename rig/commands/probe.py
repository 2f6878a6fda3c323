"""``rig probe``: what is on the bus, and whether ``rig run --hardware NAME`` can drive it.

Read-only, so it is safe on a bench that is already running: it listens for boot-ups and
heartbeats, SDO-reads 0x1000 (then identity, name, heartbeat time) of each node-ID of
``--nodes``, and asks the profile's probe module (rig.drivers.profiles.<name>.probe) about the
nodes it is configured for. No NMT command and no SDO download are sent (the rig_nodes probe
sends one SYNC: its nodes have no SDO server). Without ``--iface`` it probes the embedded
simulated device, as ``rig run`` would run on it, without starting a control run.

Exit 0: ready; 1: not ready (one line per blocker, each with its fix); 2: bad arguments or config.
"""
from __future__ import annotations

import argparse
import importlib
import json
import logging
from pathlib import Path

from rig.commands.common import add_config_arguments, add_hardware_argument, resolve_config
from rig.output import check_file, write_text

LISTEN_S = 1.0          # long enough for heartbeats of up to 500 ms to be heard twice
SCAN_TIMEOUT_S = 0.02   # per node-ID of the scan (127 node-IDs: about 2.5 s when none answers)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument("--iface", default=None, metavar="IFACE",
                   help="CAN bus as for rig run (default: embedded, the simulated device on an in-process bus)")
    add_hardware_argument(p)
    p.add_argument("--nodes", default="1-127", metavar="A-B",
                   help="node-IDs to scan: A-B, or one node-ID (default 1-127)")
    p.add_argument("--listen", type=float, default=LISTEN_S, metavar="S",
                   help=f"seconds to listen for boot-ups and heartbeats first (default {LISTEN_S:g})")
    p.add_argument("--set", action="append", default=[], metavar="PATH=VALUE", dest="settings",
                   help="override a config field as for rig run (e.g. cia402.drive.node=0x21); repeatable")
    p.add_argument("--direction", action="store_true",
                   help="run the bring-up direction check alone (control.yaml direction_check): the one probe "
                        "form that MOVES the pendulum (an open-loop doublet), with NMT and SDO writes as rig run")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the findings as JSON")
    p.add_argument("--force", action="store_true", help="with --json: overwrite FILE if it exists")


def parse_nodes(text: str) -> range:
    """``A-B`` or ``A`` (decimal or 0x hex) → the node-IDs, within CANopen's 1..127."""
    from rig.cli import UserError
    parts = text.split("-")
    try:
        if len(parts) not in (1, 2):
            raise ValueError
        lo, hi = int(parts[0], 0), int(parts[-1], 0)
    except ValueError:
        raise UserError(f"--nodes: {text!r} is not A-B or a node-ID (e.g. 1-127, 0x10-0x20)") from None
    if not 1 <= lo <= hi <= 127:
        raise UserError(f"--nodes: {text!r}: node-IDs are 1..127, A <= B")
    return range(lo, hi + 1)


def _table(rows) -> list[str]:
    out = [f"{'node':>6}  {'device':<46} {'vendor':>10} {'product':>10} {'revision':>10} {'serial':>10}  "
           f"{'NMT':<32} {'heartbeat':<16} name"]
    for r in rows:
        ident = [r.identity[k].shown() if k in r.identity else "-" for k in ("vendor", "product", "revision", "serial")]
        hb = f"{r.heartbeat_ms.value} ms" if r.heartbeat_ms.ok else "-"
        seen = r.heard.period_ms
        hb += f" (seen {seen:.0f} ms)" if seen is not None else ""
        name = r.name.value if r.name.ok else (r.name.error or "-")
        name = "-" if name is None else name
        out.append(f"  0x{r.node:02X}  {r.kind:<46} {ident[0]:>10} {ident[1]:>10} {ident[2]:>10} {ident[3]:>10}  "
                   f"{r.nmt:<32} {hb:<16} {name}")
    return out


def _objects(report) -> list[str]:
    out = [f"{'node':<8} {'object':<9} {'use':<9} {'need':<9} {'EDS':<4} {'access':<6} {'device answer':<40} name"]
    for o in report.objects:
        out.append(f"{o.role:<8} 0x{o.index:04X}:{o.sub:02X} {o.use:<9} {'required' if o.required else 'optional':<9} "
                   f"{'yes' if o.in_eds else 'no':<4} {o.access or '-':<6} {o.reading.shown():<40} {o.name}")
    return out


def _pdo_lines(report) -> list[str]:
    out = []
    for p in report.pdos:
        state = "?" if p["valid"] is None else "valid" if p["valid"] else "off"
        cob = "?" if p["cob_id"] is None else f"0x{p['cob_id']:03X}"
        out.append(f"  {p['node']:<8} {p['pdo']:<6} COB-ID {cob} {state:<5} trans {p['trans']!s:<4} "
                   f"[{', '.join(p['entries']) or 'empty'}]" + (f"  ({p['error']})" if p["error"] else ""))
    return out


def main(args: argparse.Namespace) -> int:
    from rig.cli import UserError
    nodes = parse_nodes(args.nodes)
    if not 0 <= args.listen <= 60:
        raise UserError("--listen: must be 0..60 s")
    if args.json is not None:          # refused before the bus is opened, by the one write rule
        check_file(args.json, "--json", args.force)
    cfg = resolve_config(args)
    if args.direction:
        return direction(args, cfg)
    try:
        module = importlib.import_module(f"rig.drivers.profiles.{cfg.hardware}.probe")
    except ModuleNotFoundError:
        raise UserError(f"hardware profile {cfg.hardware!r} has no probe module", code=2) from None
    from rig.drivers.scan import Listener, Scanner, listen, scan
    # canopen logs each timed-out transfer it aborts: a node-ID that does not answer is a normal
    # finding of the scan, reported in the table, not a warning
    logging.getLogger("canopen.sdo.client").setLevel(logging.CRITICAL)
    from rig.runner import rig_bus
    where = args.iface or "the embedded simulated device"
    with rig_bus(cfg, args.iface, all_frames=True) as bus:
        listener = Listener()
        listen(bus, args.listen, listener)
        scanner = Scanner(bus, SCAN_TIMEOUT_S, 1, listener)
        rows = scan(scanner, nodes, SCAN_TIMEOUT_S, listener)
        hw = cfg.hardware_config
        # the configured nodes get the profile's own timeouts (cia402.yaml sdo_timeout_s × sdo_retries)
        scanner.link.timeout = getattr(hw, "sdo_timeout_s", SCAN_TIMEOUT_S)
        scanner.link.retries = getattr(hw, "sdo_retries", 1)
        report = module.probe(scanner, listener, {r.node: r for r in rows}, hw)
    print(f"rig probe: {where}, hardware {cfg.hardware}, node-IDs {nodes.start}-{nodes.stop - 1} "
          f"(read-only{': one SYNC sent' if cfg.hardware == 'rig_nodes' else ''})")
    print(f"{len(rows)} node(s) found" + (":" if rows else ""))
    if rows:
        print("\n".join(_table(rows)))
    if report.objects:
        print("objects the bring-up uses (values read now; nothing written):")
        print("\n".join("  " + line for line in _objects(report)))
    if report.pdos:
        print("PDOs as found:")
        print("\n".join(_pdo_lines(report)))
    for line in report.checks:
        print(f"ok: {line}")
    for line in report.notes:
        print(f"note: {line}")
    ready = not report.blockers
    for line in report.blockers:
        print(f"blocker: {line}")
    verdict = (f"ready for `rig run --hardware {cfg.hardware}" + (f" --iface {args.iface}`" if args.iface else "`")
               if ready else f"not ready: {len(report.blockers)} blocker(s)")
    print(verdict)
    if args.json is not None:
        write_text(args.json, json.dumps({"iface": args.iface or "embedded", "hardware": cfg.hardware,
                                          "nodes": [r.describe() for r in rows], **report.describe(),
                                          "ready": ready, "verdict": verdict}, indent=1) + "\n",
                   "--json", args.force)
    return 0 if ready else 1


def direction(args: argparse.Namespace, cfg) -> int:
    """``rig probe --direction``: bring-up as rig run does it (NMT, SDO writes, enable), the
    direction check, the safe stop; no control loop. Exit 0: θ grows with the voltage; 1: not."""
    from rig.cli import UserError
    from rig.control.loop import ControlLoop
    from rig.runner import is_external, rig_bus
    try:
        cfg = cfg.replace(direction_check={"enabled": True})     # whatever control.yaml says for runs
    except ValueError as exc:
        raise UserError(f"config error: {exc}", code=2) from None
    dc = cfg.control.direction_check
    where = args.iface or "the embedded simulated device"
    print(f"rig probe --direction: {where}, hardware {cfg.hardware}: this MOVES the pendulum (an open-loop "
          f"doublet of +{dc.amplitude:g} V then -{dc.amplitude:g} V for {dc.pulse * 1e3:g} ms each, at most "
          f"{dc.max_motion:g} rad; control.yaml direction_check), and brings the drive up as rig run does",
          flush=True)
    with rig_bus(cfg, args.iface) as bus:
        result = ControlLoop(cfg, bus, external_bus=is_external(args.iface)).run(direction_only=True)
    found = result.direction_check or {}
    ok = found.get("outcome") == "expected" and result.exit_code == 0
    print(found.get("reason") if ok else result.reason)
    if result.shutdown:
        print(f"shutdown: {result.shutdown}")
    verdict = (f"direction ok: encoder.direction {cfg.encoder.direction} is right for this bench" if ok
               else "direction not ok: see the line above")
    print(verdict)
    if args.json is not None:
        write_text(args.json, json.dumps({"iface": args.iface or "embedded", "hardware": cfg.hardware,
                                          "direction_check": found, "reason": result.reason, "ok": ok,
                                          "verdict": verdict}, indent=1) + "\n", "--json", args.force)
    return 0 if ok else 1
