"""``rig``: the command line. Each sub-command lives in rig/commands/<name>.py."""
from __future__ import annotations

import argparse
import importlib
import sys

from rig.drivers.bus import BusOpenError
from rig.drivers.strict_config import ConfigError

# sub-command name → module under rig.commands with add_arguments(parser) and main(args) -> int
COMMANDS = {
    "run": "Run the 1 kHz control loop on the simulated device or a CAN bus.",
    "gains": "Design the state-feedback gains (discrete LQR) from the configs.",
    "study": "Regenerate the paper's Fig. 3, Tables 2-3 and Fig. 8 (plus sweeps) from the model.",
    "replay": "Replay a logged session: onto a bus, re-run it, or re-sense it offline.",
    "report": "Table 4-style report (table, Fig. 8 DFT, time plots) from session files.",
    "experiment": "Run every sensing scheme in turn (logged), then write the report.",
    "sweep": "Run a sweep file's lockstep runs (grid, random, repeats) locally or on Ray → results.csv.",
}


class UserError(Exception):
    """An error that is the user's to fix; printed as one line, exit code ``code``."""

    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.code = code


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rig", description="HIL motor-pendulum rig over CAN "
                                     "(ZOH/FOH sensing, 1 kHz feed-forward + state feedback).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, help_text in COMMANDS.items():
        module = importlib.import_module(f"rig.commands.{name.replace('-', '_')}")
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_main=module.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._main(args) or 0)
    except ConfigError as exc:
        print(f"rig: config error: {exc}", file=sys.stderr)
        return 2
    except UserError as exc:
        print(f"rig: error: {exc}", file=sys.stderr)
        return exc.code
    except BusOpenError as exc:
        print(f"rig: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("rig: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 1


if __name__ == "__main__":
    # `python -m rig.cli`: run the package's module, not this __main__ copy, so that the
    # UserError the sub-commands raise (imported from rig.cli) is the one caught above
    from rig.cli import main as _main
    sys.exit(_main())
