"""Success, failure and timeout of each task family, judged on a plain state (ROS-free).

A ``TaskCheck`` is built for one scene and fed one ``TaskState`` per tick; it
keeps the little memory a family needs (was the ball touched, which side a
tunnel was entered from, how long the robot has faced a wrong box) and
returns an ``Outcome``.  Episode ends on anything but RUNNING.

Family rules (thresholds in ``SuccessConfig``):

* go_to       - within ``reach`` of the target's surface, facing it, standing still.
                Standing still in front of a distractor instead is a failure.
* go_avoid    - as go_to; touching the obstacle is a failure.
* stop        - the ball has touched the robot and now lies still near it.
                The ball rolling on beyond the robot is a failure.
* distinguish - facing the target letter box and no longer turning.  Facing a
                wrong box, settled, for ``wrong_dwell`` seconds is a failure.
* go_through  - the base crossed the named tunnel from one end to the other.
                Crossing the other tunnel is a failure.
Every family: falling is a failure; ``timeouts[family]`` seconds is a timeout.

``terminate`` is the driver's claim that the task is done, judged as the paper's
operators judge it: the robot stops walking (Locomotion turns terminate into a
stand) and the scene gets ``terminate_settle`` seconds to come to rest; the episode
is a success if the family's rule holds within them, otherwise a failure.  Without
the window a policy that says terminate while braking in front of the target (still
at 0.3 m/s) would fail on the stillness rule it was about to meet.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from quard_sim.tasks.scenes import Scene, SceneObject


class Status(IntEnum):
    """Same numbers as quard_msgs/msg/EpisodeStatus."""
    RUNNING = 0
    SUCCESS = 1
    FAILURE = 2
    TIMEOUT = 3
    IDLE = 4


@dataclass
class SuccessConfig:
    """Thresholds of the success checks (m, rad, s, m/s)."""
    reach: float = 0.65              # base centre to object surface; the Go1's nose is ~0.3 m ahead
    face_tol: float = math.radians(25)
    still_speed: float = 0.2         # planar base speed that counts as standing still
    still_yaw_rate: float = 0.35     # rad/s
    distinguish_face_tol: float = math.radians(12)
    wrong_dwell: float = 1.5         # s facing a wrong letter box, settled, before it counts as a choice
    ball_still_speed: float = 0.15   # the touch took the ball's momentum (it came at 0.5-0.9 m/s)
    ball_near: float = 1.5           # ... and it lies this close to the robot (base centre, m)
    ball_past: float = 1.0           # ball this far beyond the robot along its motion = missed
    tunnel_exit: float = 0.3         # past the tunnel's end by this much = through
    terminate_settle: float = 1.0    # s after terminate for the robot to stop before the verdict
    timeouts: dict[str, float] = field(default_factory=lambda: {
        "go_to": 30.0, "go_avoid": 40.0, "stop": 20.0, "distinguish": 20.0, "go_through": 40.0})


@dataclass
class TaskState:
    """What the checks need to know about one instant; filled by Episode from the World."""
    t: float                                 # s since the episode started
    base_xy: tuple[float, float]
    yaw: float
    speed: float = 0.0                       # planar base speed, m/s
    yaw_rate: float = 0.0                    # rad/s
    fallen: bool = False
    touching: frozenset[str] = frozenset()   # scene bodies the robot touched since the last tick
    ball_xy: tuple[float, float] | None = None
    ball_vel: tuple[float, float] | None = None
    terminate: bool = False                  # the command asked to end the episode


@dataclass
class Outcome:
    status: Status
    detail: str = ""

    @property
    def done(self) -> bool:
        return self.status != Status.RUNNING

    @property
    def reward(self) -> float:
        return 1.0 if self.status == Status.SUCCESS else 0.0


def wrap(a: float) -> float:
    """Angle in (-pi, pi]."""
    return math.remainder(a, 2 * math.pi)


def bearing(state: TaskState, xy) -> float:
    """Angle of ``xy`` seen from the robot, relative to its heading (rad)."""
    return wrap(math.atan2(xy[1] - state.base_xy[1], xy[0] - state.base_xy[0]) - state.yaw)


def surface_dist(state: TaskState, obj: SceneObject) -> float:
    return math.dist(state.base_xy, obj.xy) - obj.half


def to_local(obj: SceneObject, xy) -> tuple[float, float]:
    """``xy`` in an object's frame (x along a tunnel's passage)."""
    dx, dy = xy[0] - obj.xy[0], xy[1] - obj.xy[1]
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    return c * dx + s * dy, -s * dx + c * dy


class TaskCheck:
    """The success / failure / timeout rule of one scene."""

    def __init__(self, scene: Scene, cfg: SuccessConfig | None = None):
        self.scene, self.cfg = scene, cfg or SuccessConfig()
        self.family = scene.family
        self.target = scene.target
        self.timeout = self.cfg.timeouts[self.family]
        self.ball_touched = False
        self.wrong_since: dict[str, float] = {}
        self.tunnel_side: dict[str, int] = {}    # body -> sign of local x when the robot entered
        self.terminated_at: float | None = None  # time of the first terminate (it is not taken back)

    def still(self, s: TaskState) -> bool:
        return s.speed <= self.cfg.still_speed and abs(s.yaw_rate) <= self.cfg.still_yaw_rate

    def at(self, s: TaskState, obj: SceneObject) -> bool:
        """Within reach of ``obj``, facing it, standing still."""
        return (surface_dist(s, obj) <= self.cfg.reach and abs(bearing(s, obj.xy)) <= self.cfg.face_tol
                and self.still(s))

    def update(self, s: TaskState) -> Outcome:
        if not all(map(math.isfinite, (s.t, s.base_xy[0], s.base_xy[1], s.yaw))):
            raise ValueError(f"task state must be finite, got {s}")
        if s.fallen:
            return Outcome(Status.FAILURE, "the robot fell")
        out = getattr(self, f"_{self.family}")(s)
        if out.done:
            return out
        if s.terminate and self.terminated_at is None:
            self.terminated_at = s.t
        if self.terminated_at is not None and s.t - self.terminated_at >= self.cfg.terminate_settle:
            return Outcome(Status.FAILURE, "terminate was sent before the task was done")
        if s.t >= self.timeout:
            return Outcome(Status.TIMEOUT, f"not done after {self.timeout:.0f} s")
        return out

    # ------------------------------------------------------------------ families
    def _go_to(self, s: TaskState) -> Outcome:
        if self.at(s, self.target):
            return Outcome(Status.SUCCESS, f"reached the {self.target.label}")
        for o in self.scene.by_role("distractor"):
            if self.at(s, o):
                return Outcome(Status.FAILURE, f"went to the {o.label} instead of the {self.target.label}")
        return Outcome(Status.RUNNING)

    def _go_avoid(self, s: TaskState) -> Outcome:
        for o in self.scene.by_role("obstacle"):
            if o.body in s.touching:
                return Outcome(Status.FAILURE, "touched the obstacle")
        return self._go_to(s)

    def _stop(self, s: TaskState) -> Outcome:
        if s.ball_xy is None or s.ball_vel is None:
            raise ValueError("the stop family needs ball_xy and ball_vel in the task state")
        self.ball_touched |= self.target.body in s.touching
        speed = math.hypot(*s.ball_vel)
        near = math.dist(s.ball_xy, s.base_xy) <= self.cfg.ball_near
        if self.ball_touched and near and speed <= self.cfg.ball_still_speed:
            return Outcome(Status.SUCCESS, f"stopped the {self.target.label}")
        if speed > 0.05:
            u = np.array(s.ball_vel) / speed
            ahead = float(np.dot(np.subtract(s.base_xy, s.ball_xy), u))   # < 0: robot is behind the ball
            if ahead < -self.cfg.ball_past:
                return Outcome(Status.FAILURE, f"the {self.target.label} rolled past")
        return Outcome(Status.RUNNING)

    def _distinguish(self, s: TaskState) -> Outcome:
        settled = self.still(s)
        if settled and abs(bearing(s, self.target.xy)) <= self.cfg.distinguish_face_tol:
            return Outcome(Status.SUCCESS, f"faced the box with {self.target.label}")
        for o in self.scene.others():
            if settled and abs(bearing(s, o.xy)) <= self.cfg.distinguish_face_tol:
                since = self.wrong_since.setdefault(o.body, s.t)
                if s.t - since >= self.cfg.wrong_dwell:
                    return Outcome(Status.FAILURE, f"chose the box with {o.label}")
            else:
                self.wrong_since.pop(o.body, None)
        return Outcome(Status.RUNNING)

    def _go_through(self, s: TaskState) -> Outcome:
        half_d = self.scene.cfg.tunnel_depth / 2
        for o in self.scene.by_role("tunnel"):
            lx, ly = to_local(o, s.base_xy)
            if abs(lx) <= half_d and abs(ly) <= o.half and o.body not in self.tunnel_side:
                self.tunnel_side[o.body] = -1 if lx < 0 else 1    # provisional; fixed below if seen outside
            side = self.tunnel_side.get(o.body)
            if side is None:
                continue
            if abs(ly) > o.half + 0.2:                    # left sideways: not a passage
                del self.tunnel_side[o.body]
            elif lx * side < 0 and abs(lx) >= half_d + self.cfg.tunnel_exit:
                if o is self.target:
                    return Outcome(Status.SUCCESS, f"went through the {o.label}")
                return Outcome(Status.FAILURE, f"went through the {o.label} instead of the {self.target.label}")
            elif lx * side > 0 and abs(lx) > half_d + 0.05:   # backed out the way it came
                del self.tunnel_side[o.body]
        return Outcome(Status.RUNNING)
