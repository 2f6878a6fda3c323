"""``rig gains``: discrete LQR state-feedback design on the linear model (eq. 8, 10).

Weights follow Bryson's rule from control.yaml's controller section: q = 1/max², so the
designer states the largest acceptable angle error, velocity error and feedback voltage.
"""
from __future__ import annotations

import argparse

import numpy as np

from rig.config.load import load_config
from rig.control.model import closed_loop_poles, lqr_gains
from rig.commands.common import add_config_arguments, plant_line


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)


def main(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, gains_required=False)
    unset = any(d.startswith("control.yaml: controller.gains") for d in cfg.defaults)
    cc = cfg.control.controller
    T = cfg.control.loop.period
    k = lqr_gains(cfg.plant, T, 1.0 / cc.max_angle_error ** 2, 1.0 / cc.max_velocity_error ** 2,
                  1.0 / cc.max_feedback_voltage ** 2)
    poles = closed_loop_poles(cfg.plant, T, k)
    print(f"discrete LQR at T = {T * 1e3:g} ms, Bryson weights: max angle error {cc.max_angle_error:g} rad, "
          f"max velocity error {cc.max_velocity_error:g} rad/s, max feedback voltage {cc.max_feedback_voltage:g} V")
    print(plant_line(cfg))
    print(f"K = [{k[0]:.2f}, {k[1]:.3f}]   (V/rad, V·s/rad)")
    print("closed-loop poles (1/s): " + ", ".join(f"{p.real:.1f}{p.imag:+.1f}j" for p in poles))
    print(f"put into control.yaml:  controller: {{gains: [{k[0]:.2f}, {k[1]:.3f}]}}")
    cur = np.array(cc.gains)
    if unset:
        print("currently configured: none (control.yaml has no controller.gains; rig run refuses it until set)")
    else:
        print(f"currently configured: [{cur[0]:g}, {cur[1]:g}]")
    return 0
