"""How much of a scene's target the head camera sees from the start, facing it, behind what else stands there.

A target the other objects hide completely is one a policy cannot find by looking (go_avoid's
obstacle is taller than the camera: benchmarks/target_visibility.py, docs/tasks.md).
"""
from __future__ import annotations

import dataclasses
import math

from quard_sim.tasks.scenes import Scene
from quard_sim.world import World


def target_pixels(scene: Scene, alone: bool = False) -> int:
    """The target's head-camera pixels with the robot at its start facing it (``alone``: every other
    object removed)."""
    if alone:
        scene = dataclasses.replace(scene, objects=[scene.target])
    with World(add_objects=scene.add_to_spec) as w:
        x, y, _ = scene.robot_start
        tx, ty = scene.target.xy
        w.reset((x, y, math.atan2(ty - y, tx - x)))
        return w.head_pixels_of(scene.target.body)


def visible_share(scene: Scene) -> float | None:
    """Share of the target's pixels the other objects leave; None for a target too small to cover one."""
    alone = target_pixels(scene, alone=True)
    return target_pixels(scene) / alone if alone else None
