"""``rig``: the command line. Each sub-command lives in rig/commands/<name>.py."""
from __future__ import annotations

# First: SIGINT/SIGTERM while the modules below import give one line and 128 + signal.
from rig.startup import install_import_handlers

install_import_handlers("rig")

import argparse  # noqa: E402
import importlib  # noqa: E402
import sys  # noqa: E402

from rig.output import OutputRefused  # noqa: E402
from rig.startup import describe, exit_status, install_startup_handlers  # noqa: E402

# sub-command name → module under rig.commands with add_arguments(parser) and main(args) -> int
COMMANDS = {
    "run": "Run the 1 kHz control loop on the simulated device or a CAN bus.",
    "gains": "Design the state-feedback gains (discrete LQR) from the configs.",
    "study": "Regenerate the paper's Fig. 3, Tables 2-3 and Fig. 8 (plus sweeps) from the model.",
    "replay": "Replay a logged session: onto a bus, re-run it, or re-sense it offline.",
    "report": "Table 4-style report (table, Fig. 8 DFT, time plots) from session files.",
    "experiment": "Run every sensing scheme in turn (logged), then write the report.",
    "sweep": "Run a sweep file's lockstep runs (grid, random, repeats) locally or on Ray → results.csv.",
    "identify": "Identify the plant (a1, a2, b0, Coulomb friction) from an open-loop excitation → plant.yaml.",
    "init": "Copy the packaged default configs to a folder for editing (then --config DIR).",
    "probe": "What is on the bus and whether rig can drive it (read-only: no NMT, no SDO write).",
}


# what to do without CAN, per command (a BusOpenError's hint; `rig run`'s is the driver's default)
NO_CAN_HINTS = {
    "experiment": "or `rig experiment` without --iface (the embedded simulated device, no CAN needed)",
    "replay": "or without a bus: `rig replay SESSION.mcap --rerun` or `--sensing all` (offline, no CAN needed)",
}


class UserError(Exception):
    """An error that is the user's to fix; printed as one line, exit code ``code``."""

    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.code = code


def _chosen(argv: list[str]) -> str | None:
    """The sub-command argv names (its first word that is one), so only that module is imported:
    a bad config is then rejected without importing what the other commands need."""
    for word in argv:
        if word in COMMANDS:
            return word
        if not word.startswith("-"):
            return None
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser. Only the sub-command ``argv`` names gets its options, so only its module is
    imported; `rig --help`, `rig` alone or an unknown command import none (scipy, matplotlib,
    python-can stay unloaded: the top-level help needs only the names and help lines above)."""
    parser = argparse.ArgumentParser(prog="rig", description="HIL motor-pendulum rig over CAN "
                                     "(ZOH/FOH sensing, 1 kHz feed-forward + state feedback).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = _chosen(argv) if argv is not None else None
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            module = importlib.import_module(f"rig.commands.{name.replace('-', '_')}")
            module.add_arguments(p)
            p.set_defaults(_main=module.main, _parser=p)
    return parser


def parse(argv: list[str]) -> argparse.Namespace:
    """The parsed command line. An option the sub-command does not know is reported by the
    sub-command's parser (its usage, `rig run: error: …`), not the top-level one's."""
    args, extra = build_parser(argv).parse_known_args(argv)
    if extra:
        args._parser.error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def _config_error() -> type[Exception]:
    """The config loader's error class, imported only when an exception is being matched
    (an ``except`` clause's expression is evaluated then): `rig --help` and `rig report`
    need neither the loader nor PyYAML."""
    from rig.config_io.strict_yaml import ConfigError
    return ConfigError


def main(argv: list[str] | None = None) -> int:
    install_startup_handlers()
    try:
        argv = sys.argv[1:] if argv is None else list(argv)
        args = parse(argv)
        return int(args._main(args) or 0)
    except (UserError, OutputRefused) as exc:
        print(f"rig: error: {exc}", file=sys.stderr)
        return exc.code
    except KeyboardInterrupt as exc:
        code = exit_status(exc)
        print(f"rig: {describe(code - 128)}", file=sys.stderr)
        return code
    except BrokenPipeError:
        return 1
    except SystemExit:           # argparse's --help and usage errors: matched before _config_error()
        raise
    except _config_error() as exc:
        print(f"rig: config error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        from rig.drivers.bus import BusOpenError   # here: python-can is not imported to reject a config
        if not isinstance(exc, BusOpenError):
            raise
        exc.hint = NO_CAN_HINTS.get(_chosen(argv or []) or "", exc.hint)
        print(f"rig: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    # `python -m rig.cli`: run the package's module, not this __main__ copy, so that the
    # UserError the sub-commands raise (imported from rig.cli) is the one caught above
    from rig.cli import main as _main
    sys.exit(_main())
