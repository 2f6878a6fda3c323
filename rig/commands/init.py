"""``rig init DIR``: copy the packaged default configs to a folder for editing.

rig runs with the packaged defaults (``rig.configs``) unless ``--config DIR`` names another
folder; it never picks up a ``./configs`` from the working directory by itself. This command
makes such a folder: the four rig configs and the Table 4 experiment, whose ``config`` then
points at the copied folder, so ``rig experiment DIR/table4.yaml`` runs the edited configs.
"""
from __future__ import annotations

import argparse
import re
import shutil
from pathlib import Path

from rig.configs import CONFIG_DIR

EXPERIMENT_FILE = "table4.yaml"
CONFIG_LINE = re.compile(r"^config:\s*null\b.*$", re.MULTILINE)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", type=Path, metavar="DIR", help="folder to create (or fill) with the config files")
    p.add_argument("--force", action="store_true", help="overwrite config files already in DIR")


def packaged_files() -> list[Path]:
    return sorted(CONFIG_DIR.glob("*.yaml")) + sorted(CONFIG_DIR.glob("*.eds"))


def main(args: argparse.Namespace) -> int:
    from ..cli import UserError
    files = packaged_files()
    target: Path = args.dir
    clash = [f.name for f in files if (target / f.name).exists()]
    if clash and not args.force:
        raise UserError(f"{target}: already has {', '.join(clash)}; edit them, or give --force to overwrite")
    try:
        target.mkdir(parents=True, exist_ok=True)
        for f in files:
            if f.name == EXPERIMENT_FILE:
                text = CONFIG_LINE.sub("config: .               # rig config directory, relative to this file "
                                       "(null: the packaged defaults)", f.read_text(encoding="utf-8"), count=1)
                (target / f.name).write_text(text, encoding="utf-8")
            else:
                shutil.copyfile(f, target / f.name)
    except OSError as exc:
        raise UserError(f"{target}: cannot write ({exc.strerror or exc})", code=1) from None
    print(f"rig init: copied {', '.join(f.name for f in files)} from {CONFIG_DIR} to {target}")
    print(f"edit them, then: rig run --config {target}   |   rig experiment {target / EXPERIMENT_FILE}")
    return 0
