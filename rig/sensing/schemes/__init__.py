"""The sensing schemes shipped with rig, one module each; every module declares ``SCHEMES``, a
tuple of :class:`rig.sensing.base.Scheme` (rig.sensing.registry finds them by module)."""
