"""The packaged default configs (``rig.configs``): the YAML files rig runs with unless
``--config DIR`` names another directory. In an editable checkout this is the repository's
``configs/``; in a regular install, the copy in site-packages (``rig init DIR`` copies it out)."""
from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parent
