"""``rig init DIR``: copy the packaged default configs to a folder for editing.

rig runs with the packaged defaults (``rig.configs``) unless ``--config DIR`` names another
folder; it never picks up a ``./configs`` from the working directory by itself. This command
makes such a folder: the four rig configs and the Table 4 experiment, whose ``config`` then
points at the copied folder, so ``rig experiment DIR/table4.yaml`` runs the edited configs.
"""
from __future__ import annotations

import argparse
import re
from pathlib import Path

from rig.configs import CONFIG_DIR
from rig.output import make_folder, write_bytes, write_text

EXPERIMENT_FILE = "table4.yaml"
CONFIG_LINE = re.compile(r"^config:\s*null\b.*$", re.MULTILINE)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", type=Path, metavar="DIR", help="folder to create (or fill) with the config files")
    p.add_argument("--force", action="store_true", help="overwrite config files already in DIR")


def packaged_files() -> list[Path]:
    """The packaged YAML files, and every file a profile's packaged config names (the cia402
    profile's eds/*.eds), so that the copy runs with every profile."""
    from rig.drivers.profiles import available, load_profile
    files = set(CONFIG_DIR.glob("*.yaml"))
    for name in available():
        profile = load_profile(name)
        referenced = getattr(profile, "referenced_files", None)
        if referenced is not None and (CONFIG_DIR / profile.CONFIG_FILE).is_file():
            files |= {Path(f).resolve() for f in referenced(profile.load_config(CONFIG_DIR / profile.CONFIG_FILE))}
    return sorted(files)


def main(args: argparse.Namespace) -> int:
    from rig.cli import UserError
    files = packaged_files()
    target: Path = args.dir
    names = [f.relative_to(CONFIG_DIR).as_posix() for f in files]
    clash = [n for n in names if (target / n).exists()]
    if clash and not args.force:
        raise UserError(f"{target}: already has {', '.join(clash)}; edit them, or give --force to overwrite")
    if target.exists() and not target.is_dir():
        raise UserError(f"{target}: is a file; DIR needs a folder")
    try:
        target.mkdir(parents=True, exist_ok=True)
        for f, name in zip(files, names):   # rig.output's rule: each file whole, replaced only with --force
            if name == EXPERIMENT_FILE:
                text = CONFIG_LINE.sub("config: .               # rig config directory, relative to this file "
                                       "(null: the packaged defaults)", f.read_text(encoding="utf-8"), count=1)
                write_text(target / name, text, "DIR", args.force)
            else:
                make_folder((target / name).parent)
                write_bytes(target / name, f.read_bytes(), "DIR", args.force)
    except OSError as exc:
        raise UserError(f"{target}: cannot write ({exc.strerror or exc})", code=1) from None
    print(f"rig init: copied {', '.join(names)} from {CONFIG_DIR} to {target}")
    print(f"edit them, then: rig run --config {target}   |   rig experiment {target / EXPERIMENT_FILE}")
    return 0
