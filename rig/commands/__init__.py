"""Sub-commands of the ``rig`` CLI."""
