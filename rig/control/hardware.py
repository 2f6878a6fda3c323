"""Which hardware component a run drives: the profile named by ``hardware`` in rig.yaml or
``--hardware NAME``, from ``rig.drivers.profiles`` (drivers know the devices; this only picks)."""
from __future__ import annotations

import can

from rig.drivers.profiles import load_profile
from rig.drivers.system import FrameStats, SystemInterface, SystemObserver, SystemTiming

from rig.config.load import RigConfig


def make_system(cfg: RigConfig, bus: can.BusABC, timing: SystemTiming, observer: SystemObserver,
                stats: FrameStats) -> SystemInterface:
    return load_profile(cfg.hardware).System(bus, timing, observer, stats, cfg.hardware_config,
                                             direction=cfg.encoder.direction)


def rig_filters(cfg: RigConfig) -> list[dict]:
    """Kernel receive filters for the frames the rig consumes under the run's profile."""
    return load_profile(cfg.hardware).rig_filters(cfg.hardware_config,
                                                  kernel_sync=cfg.control.loop.sync_source == "kernel")
