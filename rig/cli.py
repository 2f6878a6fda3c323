"""``rig``: the command line. Each sub-command lives in rig/commands/<name>.py.

Only the chosen sub-command's module is imported (``rig report`` need not load scipy or
python-can, ``rig --help`` loads none), so the command line starts fast.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# sub-command name → module under rig.commands with add_arguments(parser) and main(args) -> int
COMMANDS = {
    "run": "Run the 1 kHz control loop on the simulated device or a CAN bus.",
    "gains": "Design the state-feedback gains (discrete LQR) from the configs.",
    "study": "Regenerate the paper's Fig. 3, Tables 2-3 and Fig. 8 (plus sweeps) from the model.",
    "replay": "Replay a logged session: onto a bus, re-run it, or re-sense it offline.",
    "report": "Table 4-style report (table, Fig. 8 DFT, time plots) from session files.",
    "experiment": "Run every sensing scheme in turn (logged), then write the report.",
    "init": "Copy the packaged default configs to a folder for editing (then --config DIR).",
}


class UserError(Exception):
    """An error that is the user's to fix; printed as one line, exit code ``code``."""

    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.code = code


def _chosen_command(argv: list[str]) -> str | None:
    """The sub-command named on the command line (the first word; ``rig`` has no valued options)."""
    word = next((a for a in argv if not a.startswith("-")), None)
    return word if word in COMMANDS else None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; with ``argv``, only the sub-command it names gets its module imported and its
    options (the others stay bare entries for ``rig --help``), without, all of them."""
    only = _chosen_command(argv) if argv is not None else None
    parser = argparse.ArgumentParser(prog="rig", description="HIL motor-pendulum rig over CAN "
                                     "(ZOH/FOH sensing, 1 kHz feed-forward + state feedback).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if argv is None or name == only:
            module = importlib.import_module(f"rig.commands.{name.replace('-', '_')}")
            module.add_arguments(p)
            p.set_defaults(_main=module.main)
    return parser


def _loaded_error(module: str, name: str) -> type[BaseException] | None:
    """An exception class of a module if that module was imported (else nothing can raise it)."""
    mod = sys.modules.get(module)
    return getattr(mod, name, None) if mod is not None else None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv).parse_args(argv)
    try:
        return int(args._main(args) or 0)
    except UserError as exc:
        print(f"rig: error: {exc}", file=sys.stderr)
        return exc.code
    except BrokenPipeError:
        return 1
    except Exception as exc:
        config_error = _loaded_error("rig.drivers.strict_config", "ConfigError")
        bus_error = _loaded_error("rig.drivers.bus", "BusOpenError")
        if config_error is not None and isinstance(exc, config_error):
            print(f"rig: config error: {exc}", file=sys.stderr)
            return 2
        if bus_error is not None and isinstance(exc, bus_error):
            print(f"rig: {exc}", file=sys.stderr)
            return 1
        raise
    except KeyboardInterrupt:
        print("rig: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    # `python -m rig.cli`: run the package's module, not this __main__ copy, so that the
    # UserError the sub-commands raise (imported from rig.cli) is the one caught above
    from rig.cli import main as _main
    sys.exit(_main())
