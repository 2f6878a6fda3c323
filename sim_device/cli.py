"""``sim-device``: the simulated motor-pendulum as its own process on a CAN bus."""
from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
from pathlib import Path

from drivers.bus import BusOpenError, open_bus, resolve_iface
from drivers.protocol import load_layout
from drivers.strict_config import ConfigError

from .runner import DeviceRunner, device_filters, load_params, load_sim_config

DEFAULT_CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
DEFAULT_IFACE = "vcan0"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sim-device", description="Simulated encoder + servo amplifier + "
                                "motor-pendulum (paper eq. 8) answering the rig's CANopen frames.")
    p.add_argument("--iface", default=None,
                   help="CAN bus: vcan0/can0/any SocketCAN name, virtual[:CHANNEL], INTERFACE:CHANNEL "
                        "(python-can) or canrc (python-can's ~/.canrc); default: python-can's "
                        "configuration if it names an interface, else vcan0")
    p.add_argument("--clock", choices=("real", "sim"), default="real",
                   help="real: integrate elapsed wall time; sim: lockstep, exactly --period per SYNC")
    p.add_argument("--period", type=float, default=0.001, help="control period T in lockstep (s)")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG_DIR, metavar="DIR",
                   help="directory with rig.yaml, can.yaml, sim.yaml")
    p.add_argument("--nonlinear", action="store_true", help="use the sin θ gravity term")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        layout = load_layout(args.config / "can.yaml")
        params = load_params(args.config / "rig.yaml")
        cfg = load_sim_config(args.config / "sim.yaml")
        if args.nonlinear:
            cfg = dataclasses.replace(cfg, nonlinear=True)
        if not args.period > 0:
            raise ConfigError("command line", "--period", "must be positive")
        iface = resolve_iface(args.iface, fallback=DEFAULT_IFACE)
        bus = open_bus(iface, can_filters=device_filters(layout), bitrate=layout.spec.bitrate)
    except ConfigError as exc:
        print(f"sim-device: config error: {exc}", file=sys.stderr)
        return 2
    except BusOpenError as exc:
        print(f"sim-device: {exc}", file=sys.stderr)
        return 1
    runner = DeviceRunner(bus, layout, params, cfg, args.clock, args.period)

    def stop(signum: int, frame: object) -> None:
        runner.stop()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(f"sim-device: serving on {iface} (clock {args.clock}); Ctrl-C stops", file=sys.stderr, flush=True)
    try:
        runner.run()
    finally:
        bus.shutdown()
    if runner.error is not None:
        print(f"sim-device: CAN bus error: {runner.error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
