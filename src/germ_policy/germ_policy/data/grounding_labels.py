"""Where is the *named* target in each step's frame?  Labels for the auxiliary grounding loss.

The closed-loop policies turn past targets that are in view (docs/results.md): behaviour
cloning alone does not make the image tokens say which object the instruction names and
where it is.  These labels do, for every recorded step, at no collection cost: a bag's scene
is regenerated from its seed (``episode_scene``, the same draw ``germ collect`` made; the
regenerated instruction must equal the recorded one, else the episode gets no labels), and
the target's bearing comes from ``/odom`` at the step's camera frame.

    place 0 out of view   |bearing| > the head camera's half view (37.5 deg)
          1 left          10 deg < bearing <= half view
          2 centre        |bearing| <= 10 deg
          3 right         -half view <= bearing < -10 deg
    UNKNOWN (-1)          no label: a rolling ball (stop), or a scene that cannot be regenerated

The bearing ignores occlusion and distance, like ``benchmarks/grounding_probe.py``.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from quard_sim.robot_model import ModelConfig

PLACES = ("out of view", "left", "centre", "right")
UNKNOWN = -1
CENTRE_RAD = math.radians(10.0)
HALF_VIEW_RAD = ModelConfig().head_cam_half_view
MOVING_TARGET_FAMILIES = ("stop",)   # the ball rolls: its place is not in the scene description


def place_classes(bearing_rad) -> np.ndarray:
    """Bearings (rad, left positive) -> place classes (see the module docstring)."""
    b = np.asarray(bearing_rad, dtype=np.float64)
    out = np.where(b > CENTRE_RAD, 1, np.where(b >= -CENTRE_RAD, 2, 3))
    return np.where(np.abs(b) > HALF_VIEW_RAD, 0, out).astype(np.int64)


@lru_cache(maxsize=4096)
def target_xy(family: str, seed: int, instruction: str) -> tuple[float, float] | None:
    """The named target's (x, y) in the regenerated scene of a collected episode, or None."""
    from quard_sim.tasks import vocabulary as V
    from quard_sim.tasks.instructions import InstructionError, parse
    from quard_sim.tasks.scenes import episode_scene

    if family not in V.FAMILIES or family in MOVING_TARGET_FAMILIES:
        return None
    try:
        gait = parse(instruction).gait
    except InstructionError:
        return None
    for split in V.SPLITS:
        scene = episode_scene(family, seed, split=split, gait=gait)
        if scene.instruction == instruction:
            return scene.target.xy
    return None


def yaw_of(quat_xyzw: np.ndarray) -> np.ndarray:
    """Heading (rad) of [N, 4] quaternions in ROS (x, y, z, w) order."""
    x, y, z, w = np.moveaxis(np.asarray(quat_xyzw, dtype=np.float64), -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def target_places(family: str, seed: int, instruction: str, frame_t: np.ndarray, odom_t: np.ndarray,
                  odom_pose: np.ndarray) -> np.ndarray:
    """Place class of the named target in each frame (stamps ``frame_t``, ns), from the latest
    odometry pose (x, y, quaternion x, y, z, w; ``EpisodeSteps.odom_pose``) at or before it;
    all UNKNOWN when the episode cannot be labelled."""
    frame_t = np.asarray(frame_t)
    xy = target_xy(family, int(seed), instruction)
    if xy is None or len(odom_t) == 0:
        return np.full(len(frame_t), UNKNOWN, dtype=np.int64)
    k = np.clip(np.searchsorted(odom_t, frame_t, side="right") - 1, 0, len(odom_t) - 1)
    d = np.asarray(xy)[None, :] - odom_pose[k, :2]
    b = np.arctan2(d[:, 1], d[:, 0]) - yaw_of(odom_pose[k, 2:])
    return place_classes(np.arctan2(np.sin(b), np.cos(b)))
