"""What a driver did relative to its target, tick by tick: the failure analysis of an episode.

A success rate says that episodes failed; this says how.  Fed every policy tick
(``Episode.run(on_tick=trace.add)``), it keeps, per episode:

* ``in_view_frac``  - share of ticks with the target inside the head camera's view
* ``visible_frac``  - share of ticks on which the head camera shows at least ``MIN_VISIBLE_PX``
  pixels of the target, with what stands in front of it drawn (given ``pixels_of``, e.g.
  ``World.head_pixels_of``: one segmentation render, ~7 ms, per tick with the target's centre
  ahead of the robot).  ``in_view_frac`` counts a target behind go_avoid's obstacle as in
  view; this does not
* ``spin_frac``     - share of ticks commanding a turn on the spot (|wz| > 0.2 rad/s, no walking)
* ``first_seen_s``  - when the target first came into view (None: never)
* ``min_dist_m`` / ``final_dist_m`` - distance from the target's surface (for stop: the ball's centre)
* ``obstacle_m``    - go_avoid: closest approach of the base centre to the obstacle's surface
  (the body reaches ~0.15 m sideways and ~0.33 m ahead of it)

A timed-out episode with ``spin_frac`` near 1 and ``in_view_frac`` near the
camera's share of a full turn (75 / 360) spun past its target again and again:
a perception / grounding failure, not a walking one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from low_level_ctrl import command_space as cs
from quard_sim.robot_model import ModelConfig
from quard_sim.tasks.scenes import Scene
from quard_sim.tasks.success import TaskState, bearing

HALF_FOV = ModelConfig().head_cam_half_view
SPIN_WZ, WALK_V = 0.2, 0.1                                        # rad/s, m/s
MIN_VISIBLE_PX = 4          # a few pixels: a 0.3 m object 8 m away is ~4 pixels across at 128 x 128


def turning_on_the_spot(commands) -> np.ndarray:
    """bool [...] of commands [..., 12]: a turn (|wz| > 0.2 rad/s) without walking (< 0.1 m/s)."""
    c = np.asarray(commands, dtype=np.float64)
    i = cs.INDEX
    return (np.hypot(c[..., i["vx"]], c[..., i["vy"]]) < WALK_V) & (np.abs(c[..., i["wz"]]) > SPIN_WZ)


def obstacle_clearance(scene: Scene, xy) -> float | None:
    """Distance from ``xy`` to the nearest obstacle's surface, taken as the circle of radius ``half``
    round its centre (a box's corners stand up to 0.41 * half further out); None without one."""
    gaps = [math.dist(xy, o.xy) - o.half for o in scene.by_role("obstacle")]
    return min(gaps) if gaps else None


@dataclass
class EpisodeTrace:
    scene: Scene
    pixels_of: Callable[[str], int] | None = None   # body name -> head-camera pixels showing it
    ticks: int = 0
    in_view: int = 0
    visible: int = 0
    spinning: int = 0
    first_seen_s: float | None = None
    min_dist_m: float = math.inf
    final_dist_m: float = math.nan
    obstacle_m: float | None = None

    def add(self, record) -> None:
        """One ``StepRecord`` (state, command, report) of ``Episode.run``."""
        self.add_tick(record.state, record.command)

    def add_tick(self, state: TaskState, command) -> None:
        target = self.scene.target
        ball = self.scene.spec.family == "stop"
        xy = state.ball_xy if ball and state.ball_xy is not None else target.xy
        dist = math.dist(state.base_xy, xy) - (0.0 if ball else target.half)
        self.ticks += 1
        b = abs(bearing(state, xy))
        if b <= HALF_FOV:
            self.in_view += 1
            if self.first_seen_s is None:
                self.first_seen_s = round(state.t, 2)
        if self.pixels_of is not None and b < math.pi / 2:   # behind the robot: not drawn (saves the render)
            self.visible += int(self.pixels_of(target.body) >= MIN_VISIBLE_PX)
        self.spinning += int(turning_on_the_spot(command))
        self.min_dist_m = min(self.min_dist_m, dist)
        self.final_dist_m = dist
        gap = obstacle_clearance(self.scene, state.base_xy)
        if gap is not None:
            self.obstacle_m = gap if self.obstacle_m is None else min(self.obstacle_m, gap)

    def summary(self) -> dict:
        n = max(self.ticks, 1)
        return {"in_view_frac": round(self.in_view / n, 3),
                **({"visible_frac": round(self.visible / n, 3)} if self.pixels_of is not None else {}),
                "spin_frac": round(self.spinning / n, 3),
                "first_seen_s": self.first_seen_s,
                "min_dist_m": round(self.min_dist_m, 2) if self.ticks else None,
                "final_dist_m": round(self.final_dist_m, 2) if self.ticks else None,
                **({"obstacle_m": round(self.obstacle_m, 2)} if self.obstacle_m is not None else {})}
