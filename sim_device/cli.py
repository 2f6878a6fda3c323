"""``sim-device``: the simulated motor-pendulum as its own process on a CAN bus."""
from __future__ import annotations

# First: SIGINT/SIGTERM while the modules below import give one line and 128 + signal.
from rig.startup import install_import_handlers

install_import_handlers("sim-device")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from rig.configs import CONFIG_DIR  # noqa: E402
from rig.drivers.bus import BusOpenError, open_bus, resolve_iface  # noqa: E402
from rig.drivers.profiles import DEFAULT_PROFILE, available, load_profile  # noqa: E402
from rig.drivers.canopen_ids import emcy_text  # noqa: E402
from rig.config_io.strict_yaml import ConfigError, read_yaml, revalidate  # noqa: E402
from rig.startup import describe, exit_status, install_startup_handlers  # noqa: E402

from rig.sim_device.runner import DeviceRunner, device_filters, load_params, load_sim_config  # noqa: E402

# --flag → FaultConfig field; each overrides the faults: section of sim.yaml
FAULT_FLAGS = {
    "drop_rx": "drop_rx_rate", "drop_tx": "drop_tx_rate", "encoder_latency": "encoder_latency_s",
    "encoder_jitter": "encoder_jitter_s", "stall_after": "stall_after_s", "corrupt_rate": "corrupt_rate",
    "corrupt_kind": "corrupt_kind", "amp_fault_at": "amp_fault_at_s", "amp_fault_code": "amp_fault_code",
    "fault_seed": "seed",
}

DEFAULT_CONFIG_DIR = CONFIG_DIR
DEFAULT_IFACE = "vcan0"
# without CAN this process has no bus to serve the device on: rig can run the same device inside itself
NO_CAN_HINT = "or, without CAN, no bus to serve on: `rig run` (no --iface) runs this simulated device inside rig"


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
    p.add_argument("--hardware", default=None, metavar="NAME",
                   help=f"device profile to play: {', '.join(available())} (default: rig.yaml's hardware, rig_nodes)")
    p.add_argument("--nonlinear", action="store_true", help="use the sin θ gravity term")
    p.add_argument("--master-timeout", type=float, default=None, metavar="MS",
                   help="amplifier master watchdog: 0 V and EMCY 0x8130 after this long without SYNC or "
                        "master heartbeat (default: sim.yaml, else can.yaml's amplifier_master_timeout_ms)")
    f = p.add_argument_group("fault injection (override the faults: section of sim.yaml)")
    f.add_argument("--drop-rx", type=float, metavar="RATE", help="fraction of the rig's frames lost")
    f.add_argument("--drop-tx", type=float, metavar="RATE", help="fraction of the device's frames lost")
    f.add_argument("--encoder-latency", type=float, metavar="S", help="added delay of each encoder answer")
    f.add_argument("--encoder-jitter", type=float, metavar="S", help="plus uniform random 0..S")
    f.add_argument("--stall-after", type=float, metavar="S", help="transmit nothing after S s of device time")
    f.add_argument("--corrupt-rate", type=float, metavar="RATE", help="fraction of the device's frames corrupted")
    f.add_argument("--corrupt-kind", choices=("dlc", "payload", "id", "mixed"), help="how they are corrupted")
    f.add_argument("--amp-fault-at", type=float, metavar="S", help="amplifier fault (EMCY, 0 V) at S s")
    f.add_argument("--amp-fault-code", type=lambda x: int(x, 0), metavar="CODE",
                   help="its EMCY error code (default 0x2310 over-current)")
    f.add_argument("--fault-seed", type=int, metavar="N", help="seed of the fault RNG")
    return p


def apply_flags(cfg, args: argparse.Namespace):
    """sim.yaml's SimConfig with the command line's overrides, validated like the file."""
    changes = {field: getattr(args, flag) for flag, field in FAULT_FLAGS.items() if getattr(args, flag) is not None}
    try:
        faults = revalidate(cfg.faults, "command line", **changes)
    except ConfigError as exc:
        flag = next((fl for fl, fd in FAULT_FLAGS.items() if fd == exc.field), exc.field)
        raise ConfigError("command line", "--" + flag.replace("_", "-"), exc.problem) from None
    cfg = dataclasses.replace(cfg, faults=faults)
    if args.nonlinear:
        cfg = dataclasses.replace(cfg, nonlinear=True)
    if args.master_timeout is not None:
        try:
            cfg = revalidate(cfg, "command line", master_timeout_ms=args.master_timeout)
        except ConfigError as exc:
            raise ConfigError("command line", "--master-timeout", exc.problem) from None
    return cfg


def event_printer(runner_t0: list[float]):
    """Prints the device's rare events (amplifier faults) with device and monotonic time."""
    def on_event(kind: str, now: float, data: dict) -> None:
        code = data.get("code", 0)
        extra = ""
        if "after_master_s" in data:
            extra = f", {data['after_master_s'] * 1e3:.3f} ms after the last master frame"
        print(f"sim-device: {kind} 0x{code:04X} ({emcy_text(code)}) at t={now:.6f} s "
              f"(monotonic {runner_t0[0] + now:.6f}){extra}: output 0 V, EMCY sent", file=sys.stderr, flush=True)
    return on_event


def main(argv: list[str] | None = None) -> int:
    """Start-up signals (until it serves) give one line and 128 + signal; once serving, SIGINT and
    SIGTERM stop it cleanly (exit 0)."""
    install_startup_handlers()
    try:
        return _main(argv)
    except KeyboardInterrupt as exc:
        code = exit_status(exc)
        print(f"sim-device: {describe(code - 128)} during start-up", file=sys.stderr)
        return code


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    try:
        rig_yaml = args.config / "rig.yaml"
        name = args.hardware or read_yaml(rig_yaml).get("hardware", DEFAULT_PROFILE)
        try:
            profile = load_profile(name)
        except ValueError as exc:
            raise ConfigError("command line" if args.hardware else str(rig_yaml),
                              "--hardware" if args.hardware else "hardware", str(exc)) from None
        layout = profile.load_config(args.config / profile.CONFIG_FILE)
        params = load_params(rig_yaml, profile.input_mode(layout))
        cfg = apply_flags(load_sim_config(args.config / "sim.yaml"), args)
        if not args.period > 0:
            raise ConfigError("command line", "--period", "must be positive")
        iface = resolve_iface(args.iface, fallback=DEFAULT_IFACE)
        bus = open_bus(iface, can_filters=device_filters(layout, name), bitrate=profile.bitrate(layout))
    except ConfigError as exc:
        print(f"sim-device: config error: {exc}", file=sys.stderr)
        return 2
    except BusOpenError as exc:
        exc.hint = NO_CAN_HINT
        print(f"sim-device: {exc}", file=sys.stderr)
        return 1
    try:
        t0: list[float] = [0.0]
        try:
            runner = DeviceRunner(bus, layout, params, cfg, args.clock, args.period, on_event=event_printer(t0),
                                  profile=name)
        except ConfigError as exc:             # what the device cannot play (an EDS's mapping, a setting)
            print(f"sim-device: config error: {exc}", file=sys.stderr)
            return 2
        t0[0] = runner.t0

        def stop(signum: int, frame: object) -> None:
            runner.stop()

        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop)
        print(f"sim-device: serving on {iface} (hardware {name}, clock {args.clock}); Ctrl-C stops",
              file=sys.stderr, flush=True)
        runner.run()
    finally:
        bus.shutdown()
    if runner.error is not None:
        print(f"sim-device: CAN bus error: {runner.error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
