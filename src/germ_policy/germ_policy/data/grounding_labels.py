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
    UNKNOWN (-1)          no label: a scene that cannot be regenerated, or a stop ball that
                          may have been touched

Stop's ball rolls: its place comes from its free roll in the regenerated scene
(``Scene.ball_roll``, a few cm from the MuJoCo ball) at the frame's time since the episode
start, until the robot first comes within ``BALL_CONTACT_M`` of it; from then on a touch may
have sent it elsewhere, and the episode's remaining frames get no label.

Where the ball will *pass* (``ball_pass_sides``: left of the robot, through it, right; body
frame) is the side the stop expert steps to, and no single frame shows it: the history's drift
does.  It labels ``benchmarks/ball_motion_probe.py``'s test of whether the image tokens carry
that drift, and ``germ train --pass-weight``'s auxiliary loss.

The bearing ignores occlusion and distance, like ``benchmarks/grounding_probe.py``.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from quard_sim.robot_model import ModelConfig

PLACES = ("out of view", "left", "centre", "right")
UNKNOWN = -1
PASS_LEFT, PASS_CENTRE, PASS_RIGHT = 1, 2, 3    # ball_pass_sides, numbered like the places
PASS_CENTRE_M = 0.2   # the line passes this close to the base centre: no need to step (the nose is 0.25 m)
CENTRE_RAD = math.radians(10.0)
HALF_VIEW_RAD = ModelConfig().head_cam_half_view
BALL_CONTACT_M = 0.6   # base centre to ball centre: nose 0.25 + ball 0.14, with room for the legs


def place_classes(bearing_rad) -> np.ndarray:
    """Bearings (rad, left positive) -> place classes (see the module docstring)."""
    b = np.asarray(bearing_rad, dtype=np.float64)
    out = np.where(b > CENTRE_RAD, 1, np.where(b >= -CENTRE_RAD, 2, 3))
    return np.where(np.abs(b) > HALF_VIEW_RAD, 0, out).astype(np.int64)


@lru_cache(maxsize=4096)
def regenerated_scene(family: str, seed: int, instruction: str):
    """The regenerated scene of a collected episode, or None when none has its instruction."""
    from quard_sim.tasks import vocabulary as V
    from quard_sim.tasks.instructions import InstructionError, parse
    from quard_sim.tasks.scenes import episode_scene

    if family not in V.FAMILIES:
        return None
    try:
        gait = parse(instruction).gait
    except InstructionError:
        return None
    for split in V.SPLITS:
        scene = episode_scene(family, seed, split=split, gait=gait)
        if scene.instruction == instruction:
            return scene
    return None


def target_xy(family: str, seed: int, instruction: str) -> tuple[float, float] | None:
    """The named target's (x, y) in the regenerated scene of a collected episode (for stop: where
    the ball starts), or None."""
    scene = regenerated_scene(family, int(seed), instruction)
    return None if scene is None else scene.target.xy


def named_others(family: str, seed: int, instruction: str) -> list[tuple[str, tuple[float, float]]]:
    """The scene's other objects an instruction could name (go_to / go_avoid's distractors, the
    other letter boxes, the other tunnel): for each, the episode's instruction naming it instead of
    the target, and where it stands.  Only rewordings the parser reads as that object are kept;
    none for stop (one ball), the obstacle, or a scene that cannot be regenerated."""
    from quard_sim.tasks.instructions import InstructionError, parse

    scene = regenerated_scene(family, int(seed), instruction)
    if scene is None or scene.target.label not in instruction:
        return []
    out = []
    for o in scene.objects:
        if o.is_target or o.role not in ("distractor", "letter_box", "tunnel"):
            continue
        text = instruction.replace(scene.target.label, o.label)
        try:
            if parse(text).target != o.label:
                continue
        except InstructionError:
            continue
        out.append((text, o.xy))
    return out


def object_places(xy, frame_t: np.ndarray, odom_t: np.ndarray, odom_pose: np.ndarray) -> np.ndarray:
    """Place class of a still object at ``xy`` in each frame (stamps ``frame_t``, ns), from the
    latest odometry pose at or before it; all UNKNOWN without odometry."""
    if len(odom_t) == 0:
        return np.full(len(frame_t), UNKNOWN, dtype=np.int64)
    base, yaw = poses_at(np.asarray(frame_t), odom_t, odom_pose)
    d = np.asarray(xy, dtype=np.float64)[None, :] - base
    return place_classes(wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - yaw))


def yaw_of(quat_xyzw: np.ndarray) -> np.ndarray:
    """Heading (rad) of [N, 4] quaternions in ROS (x, y, z, w) order."""
    x, y, z, w = np.moveaxis(np.asarray(quat_xyzw, dtype=np.float64), -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def poses_at(frame_t: np.ndarray, odom_t: np.ndarray, odom_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The base (x, y) [N, 2] and heading [N] of the latest odometry pose at or before each frame."""
    k = np.clip(np.searchsorted(odom_t, frame_t, side="right") - 1, 0, len(odom_t) - 1)
    return odom_pose[k, :2], yaw_of(odom_pose[k, 2:])


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(angle), np.cos(angle))


def ball_pass_sides(family: str, seed: int, instruction: str, frame_t: np.ndarray, odom_t: np.ndarray,
                    odom_pose: np.ndarray, start_t: int) -> np.ndarray:
    """Where the stop ball's line will pass the robot, per frame: PASS_LEFT (1), PASS_CENTRE (2:
    within PASS_CENTRE_M of the base centre), PASS_RIGHT (3), or UNKNOWN where no camera could
    tell (the ball out of view, lying still or already past the robot) or nothing is known (not
    a stop episode, the robot may have touched it).  Measured at the line's closest point to the
    base, in the body frame: where the stop expert steps to; a frame shows only where the ball
    is, the history how it drifts."""
    frame_t = np.asarray(frame_t)
    unknown = np.full(len(frame_t), UNKNOWN, dtype=np.int64)
    scene = regenerated_scene(family, int(seed), instruction)
    if scene is None or not scene.by_role("ball") or len(odom_t) == 0:
        return unknown
    base, yaw = poses_at(frame_t, odom_t, odom_pose)
    t = (frame_t - start_t) * 1e-9
    xy = scene.ball_roll(t)
    rolling = np.hypot(*(scene.ball_roll(t + 0.05) - xy).T) > 1e-4
    v = np.asarray(scene.by_role("ball")[0].velocity, dtype=np.float64)
    u = v / max(float(np.linalg.norm(v)), 1e-12)
    along = (base - xy) @ u                           # > 0: the ball still comes towards the base
    closest = xy + along[:, None] * u[None, :] - base
    side = -np.sin(yaw) * closest[:, 0] + np.cos(yaw) * closest[:, 1]   # body frame, left > 0
    d = xy - base
    in_view = np.abs(wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - yaw)) <= HALF_VIEW_RAD
    out = np.where(side > PASS_CENTRE_M, PASS_LEFT, np.where(side >= -PASS_CENTRE_M, PASS_CENTRE, PASS_RIGHT))
    out[~(rolling & (along > 0) & in_view)] = UNKNOWN
    near = np.flatnonzero(np.hypot(d[:, 0], d[:, 1]) < BALL_CONTACT_M)
    if len(near):
        out[near[0]:] = UNKNOWN
    return out


def target_places(family: str, seed: int, instruction: str, frame_t: np.ndarray, odom_t: np.ndarray,
                  odom_pose: np.ndarray, start_t: int | None = None) -> np.ndarray:
    """Place class of the named target in each frame (stamps ``frame_t``, ns), from the latest
    odometry pose (x, y, quaternion x, y, z, w; ``EpisodeSteps.odom_pose``) at or before it;
    all UNKNOWN when the episode cannot be labelled.  Stop needs ``start_t`` (ns, the episode's
    start: ``EpisodeSteps.start_t``) to know how far the ball has rolled."""
    frame_t = np.asarray(frame_t)
    scene = regenerated_scene(family, int(seed), instruction)
    unknown = np.full(len(frame_t), UNKNOWN, dtype=np.int64)
    ball = scene is not None and bool(scene.by_role("ball"))
    if scene is None or len(odom_t) == 0 or (ball and start_t is None):
        return unknown
    if not ball:
        return object_places(scene.target.xy, frame_t, odom_t, odom_pose)
    base, yaw = poses_at(frame_t, odom_t, odom_pose)
    d = scene.ball_roll((frame_t - start_t) * 1e-9) - base
    places = place_classes(wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - yaw))
    near = np.flatnonzero(np.hypot(d[:, 0], d[:, 1]) < BALL_CONTACT_M)
    if len(near):   # once the robot may have touched the ball, its free roll says nothing
        places[near[0]:] = UNKNOWN
    return places
