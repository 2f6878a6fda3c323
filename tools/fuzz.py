#!/usr/bin/env python3
"""Long fuzz runs of rig's bad-input handling (issue 11); the test suite runs short seeded ones.

    python tools/fuzz.py sessions --rounds 2000 --seed 1     # damaged session files
    python tools/fuzz.py configs --n 1000 --seed 11 --cli 100   # mutated config directories
    python tools/fuzz.py writers --sequences 300 --seed 1         # command sequences vs the write rule

Each subcommand lives in its own module (tools/fuzz_<name>.py) with ``add_arguments`` and
``main``; add one to SUBCOMMANDS to add a fuzzer.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SUBCOMMANDS = {"sessions": ("fuzz_sessions", "damaged session files against report, replay and can.LogReader"),
               "configs": ("fuzz_configs", "mutated copies of configs/ through load_config and `rig run`"),
               "writers": ("fuzz_writers", "random command sequences against the write rule (rig.output), "
                                           "with SIGINTs while files are written")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    modules = {}
    for name, (module, help_text) in SUBCOMMANDS.items():
        modules[name] = importlib.import_module(module)
        modules[name].add_arguments(sub.add_parser(name, help=help_text, description=modules[name].__doc__))
    args = ap.parse_args(argv)
    return modules[args.command].main(args)


if __name__ == "__main__":
    sys.exit(main())
