"""The privileged expert: reads the true scene and state, emits the 12-d command each tick.

It knows where everything is (the scene) and sees the true robot and ball
state (a ``TaskState``), so it needs no camera.  Per family:

* go_to / go_avoid - A* path around every non-target object to a stand-off
  point in front of the target, pure-pursuit along it, then face the target.
* stop        - intercept: the earliest point of the ball's straight roll the
  robot can reach in time; walk there sideways/forwards while facing the ball
  so it runs into the front legs; a ball that lies still is walked up to.
* distinguish - turn on the spot until the target box is straight ahead.
* go_through  - A* to a point on the tunnel's axis in front of its nearer
  end, then straight through and out the other end.

Search first: while the target (the ball for stop) has not yet been inside the head
camera's view, the expert turns on the spot to the left, whatever side it is really
on.  Turning the short way to a target behind the robot uses knowledge the camera
does not have: a policy imitating it from images sees the same frames followed by
left turns in some demos and right turns in others, and learnt to turn either way
(its turn direction matched the expert's on ~50 % of held-out steps).  Once seen,
the target is in the image history and the privileged behaviour below follows.  With
``forget_after_s`` (DAgger labels) a target out of view for longer than the policy's
image memory is searched for again.

With ``watch_target`` the expert walks its go_to / go_avoid / go_through paths crabwise,
facing the target, so that what it walks towards stays in the camera's view.  With
``stop_track_gain`` stop steps towards where the ball is now instead of intercepting it, and
with ``stop_pursue`` it walks straight at it.

Speed word -> cruise speed and turn rate (vocabulary.SPEED_WORDS / TURN_RATES);
gait word -> theta1..3 (command_space.GAITS).  terminate = 1 once the
family's success check (the expert keeps its own copy) says the task is done.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from low_level_ctrl import command_space as cs
from quard_sim.robot_model import ModelConfig
from quard_sim.tasks import vocabulary as V
from quard_sim.tasks.path_planner import Circle, GridPlanner, PlannerConfig, Rect
from quard_sim.tasks.scenes import Scene, SceneObject
from quard_sim.tasks.success import SuccessConfig, TaskCheck, TaskState, bearing, surface_dist, wrap

I = cs.INDEX


@dataclass
class ExpertConfig:
    """Hyper-parameters of the privileged expert."""
    frequency: dict[str, float] = field(default_factory=lambda: {"slowly": 2.0, "normally": 2.5, "quickly": 3.0})
    # m/s, backward speed allowed per gait (command_space.GAITS key): a bound barely turns
    # while backing up (0.02 of 0.6 rad/s at -0.3 m/s) and a pace backing up at 0.5 m/s
    # while turning at 0.9 rad/s can tip over, so with them the expert turns first and then
    # walks forward or sideways
    max_backward: dict[str, float] = field(default_factory=lambda: {
        "trot": 1.0, "pace": 0.3, "bound": 0.05, "pronk": 1.0})
    backward_turn: float = 0.25     # rad/s, the backward limit applies only while turning faster
    lookahead: float = 0.45         # m, pure-pursuit look-ahead along the path
    k_yaw: float = 2.0              # rad/s of yaw rate per rad of heading error
    turn_in_place: float = math.radians(55)   # larger heading errors: turn before walking
    k_slow: float = 0.7             # 1/s, speed = k_slow * distance-to-goal near the goal ...
    min_speed: float = 0.12         # ... but not below this while still walking
    max_lat_acc: float = 0.8        # m/s^2, yaw rate <= this / speed: no sharp turns at a run
    # ... per gait where lower: a bound at 0.8 m/s turning at 1.1 rad/s tipped over in a tunnel approach
    gait_lat_acc: dict[str, float] = field(default_factory=lambda: {"bound": 0.5})
    search_view: float = math.radians(30)  # |bearing| below which the target counts as seen
                                    # (the head camera sees +-37.5 deg; a margin keeps it in frame)
    search_rate_stop: float = 1.2   # rad/s, stop searches at this rate whatever the speed word
    # > 0: forget a target that has been outside the camera's view (camera_half_fov) this long
    # and search again. DAgger labels use the policy's image memory (6 ticks, 1.2 s) here: in
    # the policy's own states the target is often out of view, and turning the short way to it
    # is knowledge no frame holds (59 % of the expert's turns in rt1's rollouts). 0: never.
    forget_after_s: float = 0.0
    camera_half_fov: float = ModelConfig().head_cam_half_view   # rad, the head camera's half view
    # > 0: on its path the expert keeps facing the target and walks crabwise (sideways and
    # forwards), whenever the path's direction is within this angle of the target's; 0: it
    # faces along the path.  Facing along the path, the expert walks with the target out of
    # the camera's view on 35-48 % of its walking ticks in go_avoid and go_through (around
    # the obstacle, round to the tunnel's entrance; 1 % in go_to): the frames then show only
    # floor flowing past, followed by more walking.  Off by default: a germ trained on the
    # watching expert's go_avoid / go_through demos did worse (41 vs 46.5 %; the obstacle
    # leaves the view when passed sideways; docs/results.md, thirteenth session).
    watch_target: float = 0.0       # rad
    standoff: float = 0.42          # m, goal distance from the target's surface (success reach: 0.65)
    goal_tol: float = 0.12          # m, close enough to the goal point: stop and face
    face_tol: float = math.radians(4)   # heading error at which the final turn stops
    tunnel_approach: tuple[float, float] = (0.9, 1.6)  # m before the tunnel's end: on-axis waypoints
    tunnel_exit: float = 1.0        # m past the far end where the straight run ends
    intercept_horizon: float = 8.0  # s of ball roll considered for interception
    intercept_margin: float = 0.6   # s, arrive this much before the ball
    ball_slow: float = 0.1          # m/s, slower balls are walked up to instead of intercepted
    ball_settle: float = 0.2        # m/s, a touched ball slower than this is left to settle (at 0.35
                                    # a hop-deflected ball rolled away unchased: pronk, bound)
    ball_contact_push: float = 0.12 # m, walk this far into a still ball to touch it
    nose: float = 0.25              # m, base centre to the front legs (where the ball should hit)
    brace_time: float = 1.0         # s, on the ball's line this long before it arrives: stand still,
                                    # since stepping or turning legs kick the ball away
    k_place: float = 1.5            # 1/s, sideways placement gain when stepping onto the ball's line
    # > 0: stop tracks instead of intercepting: once it faces the rolling ball it holds that
    # heading and steps sideways at this gain (1/s) times the ball's sideways offset in the body
    # frame, which one camera frame shows (where the ball is left or right of centre).  The
    # interception goes where the ball *will be*, which only the ball's drift over the image
    # history tells, and policies trained on it picked the side at chance.  0: intercept.
    stop_track_gain: float = 0.0
    # s, > 0: once it has found the rolling ball, stop stands facing it this long before it
    # intercepts.  Found after a search turn, the ball's drift is not yet in the image history
    # (its frames swept past while turning), so a camera policy cannot know the side of the
    # expert's first sidesteps; looking first makes them follow from frames the policy has.
    # 0: intercept at once.
    stop_look: float = 0.0
    # With stop_look: once the found ball is faced, hold that heading for the rest of the look
    # instead of turning to keep it centred, so its drift shows in the image itself rather than
    # in the background swinging past (4 deg of face_tol are ~7 px at 128 px).
    stop_look_hold: bool = False
    # m, > 0: stop's interception steps at one speed: forwards / sideways at the speed word's cruise
    # speed or not at all, each axis still while the goal is within this of the robot on it.  The
    # intercepting walk's body-frame velocity turns with the heading, so a sidestep spreads over
    # a hundred vy bins, each the data's bin of a sample or two against a still robot's single one
    # (the policy steps on a third of the ticks the expert does); at one speed per word and side
    # it falls on one bin.  0: walk straight at the goal, slowing near it.
    stop_bang_bang: float = 0.0
    # True: stop pursues instead of intercepting: once it has found the rolling ball it walks
    # straight at where the ball is now, facing it, and braces as the interception does once the
    # ball's line comes through it.  Every command then follows from the ball's place in the
    # current frame (its bearing, and its size for how near it is); the interception's goal is
    # where the ball *will be*, which policies trained on it guessed (the side at chance).  The
    # pursuit lags the roll: it stops 40 % of 40 MuJoCo balls, the interception 82.5 %.
    # False: intercept.
    stop_pursue: bool = False
    # m added to the planner's inflation round go_avoid's obstacle only (tunnels and the other
    # families keep the default: a wider inflation closes a tunnel's 0.9 m passage).  The policy
    # touched the obstacle in 15 of its 25 failed go_avoid episodes; trained on demos with 0.3 m
    # more it touched it in 2 and spun in place instead (docs/results.md, twenty-sixth session).
    # 0: the default.
    avoid_margin: float = 0.0
    # "left" / "right": go_avoid passes its obstacle on this side (as seen from the start, facing the
    # target) unless that path is over avoid_side_detour times the shortest.  The shortest side is
    # the one away from the obstacle's offset (90 % of seen scenes), an offset of a few centimetres a
    # 128-px camera hardly resolves, so a camera policy sees the same frames followed by detours to
    # either side (the search turns' problem, solved the same way: one side).  "": the shortest side.
    avoid_side: str = ""
    avoid_side_detour: float = 1.5
    planner: PlannerConfig = field(default_factory=PlannerConfig)

    def __post_init__(self):
        if self.avoid_side not in ("", "left", "right"):
            raise ValueError(f"avoid_side must be 'left', 'right' or '', got {self.avoid_side!r}")


def obstacle_shapes(objs: list[SceneObject], depth: float, wall: float) -> list:
    """Planning footprints of scene objects (circles, and rectangles for tunnels)."""
    out = []
    for o in objs:
        if o.role == "tunnel":
            out.append(Rect(o.xy[0], o.xy[1], o.yaw, depth / 2 + wall, o.half + 2 * wall))
        elif o.role == "ball":
            continue                       # the ball moves; it is the goal, never an obstacle
        else:
            r = o.half * math.sqrt(2) if o.shape in ("cube", "box") else o.half
            out.append(Circle(o.xy[0], o.xy[1], r))
    return out


def path_length(path) -> float:
    return sum(math.dist(a, b) for a, b in zip(path[:-1], path[1:]))


# What ``Expert.phase`` can say it is doing (germ eval --shadow reports per phase).
PHASES = ("start", "search", "walk", "face", "turn", "look", "intercept", "brace", "touch", "hold", "track",
          "pursue")


class Expert:
    """``Expert(scene).act(state) -> 12-d command`` (clamped to command_space's ranges)."""

    def __init__(self, scene: Scene, cfg: ExpertConfig | None = None, success_cfg: SuccessConfig | None = None):
        self.scene, self.cfg = scene, cfg or ExpertConfig()
        self.spec = scene.spec
        self.check = TaskCheck(scene, success_cfg)
        self.v_max = V.SPEED_WORDS[self.spec.speed]
        self.w_max = V.TURN_RATES[self.spec.speed]
        self.base = cs.STAND.copy()
        self.base[I["theta1"]:I["theta3"] + 1] = cs.GAITS[self.spec.gait_name]
        self.base[I["frequency"]] = self.cfg.frequency[self.spec.speed]
        self.path: list[tuple[float, float]] | None = None
        self.goal: tuple[float, float] | None = None
        self.done = False
        self.seen = False
        self.seen_at = math.inf         # sim time the target was found (search ended)
        self.last_in_view = -math.inf   # sim time the target was last inside the camera's view
        self.hold_yaw: float | None = None  # stop_track_gain: the heading held while tracking
        self.look_faced = False             # stop_look_hold: the found ball has been faced
        self.phase = "start"

    # ------------------------------------------------------------------ public
    def act(self, s: TaskState) -> np.ndarray:
        """The command for state ``s``; terminate = 1 once the task is done."""
        if self.done or self.check.update(s).status.name == "SUCCESS":
            self.done = True
            return self._command(0.0, 0.0, 0.0, s, terminate=True)
        stop = self.scene.family == "stop"
        off = abs(bearing(s, s.ball_xy if stop else self.scene.target.xy))
        if off < self.cfg.camera_half_fov:
            self.last_in_view = s.t
        elif self.seen and 0 < self.cfg.forget_after_s < s.t - self.last_in_view:
            self.seen = False            # out of view, and out of the image history: look again
        if not self.seen:
            self.seen = off < self.cfg.search_view
            self.seen_at = s.t
            if not self.seen:
                self.phase = "search"    # the ball will not wait for a slow look round
                return self._command(0.0, 0.0, self.cfg.search_rate_stop if stop else self.w_max, s)
        vx_w, vy_w, wz = getattr(self, f"_{self.scene.family}")(s)
        return self._command(vx_w, vy_w, wz, s)

    # ------------------------------------------------------------------ helpers
    def _command(self, vx_w: float, vy_w: float, wz: float, s: TaskState, terminate: bool = False) -> np.ndarray:
        """World-frame velocity -> body-frame command with the gait and posture fields."""
        c, sn = math.cos(s.yaw), math.sin(s.yaw)
        cmd = self.base.copy()
        cmd[I["vx"]] = c * vx_w + sn * vy_w
        if abs(wz) > self.cfg.backward_turn:
            cmd[I["vx"]] = max(cmd[I["vx"]], -self.cfg.max_backward.get(self.spec.gait_name, 1.0))
        cmd[I["vy"]] = -sn * vx_w + c * vy_w
        cmd[I["wz"]] = wz
        cmd[I["terminate"]] = 1.0 if terminate else 0.0
        return cs.clamp(cmd)

    def _turn(self, err: float) -> float:
        return float(np.clip(self.cfg.k_yaw * err, -self.w_max, self.w_max))

    def _face(self, s: TaskState, xy) -> tuple[float, float, float]:
        err = bearing(s, xy)
        return 0.0, 0.0, (0.0 if abs(err) < self.cfg.face_tol else self._turn(err))

    def _planner(self, objs: list[SceneObject], extra: tuple = ()) -> GridPlanner:
        sc, pc = self.scene.cfg, self.cfg.planner
        if self.cfg.avoid_margin > 0 and self.scene.family == "go_avoid":
            pc = replace(pc, robot_radius=pc.robot_radius + self.cfg.avoid_margin)
        return GridPlanner(obstacle_shapes(objs, sc.tunnel_depth, sc.tunnel_wall) + list(extra), pc)

    def _plan_avoid(self, start, planner: GridPlanner, goal) -> list[tuple[float, float]]:
        """go_avoid's path, on ``avoid_side`` of the obstacle: a thin wall from the obstacle out to
        the other side closes that way round, unless going round it costs too much."""
        shortest = planner.plan(start, goal)
        if not self.cfg.avoid_side:
            return shortest
        obs = self.scene.by_role("obstacle")[0]
        d = np.subtract(self.scene.target.xy, start)
        left = np.array([-d[1], d[0]]) / max(float(np.linalg.norm(d)), 1e-9)
        away = -left if self.cfg.avoid_side == "left" else left
        reach = 4.0                        # m: past anything the start box and the obstacle's size allow
        c = np.array(obs.xy) + away * reach / 2
        wall = Rect(float(c[0]), float(c[1]), math.atan2(away[1], away[0]), reach / 2, 0.02)
        try:
            sided = self._planner(self.scene.others(), (wall,)).plan(start, goal)
        except ValueError:                 # the wall closed the goal in: take the shortest way
            return shortest
        return sided if path_length(sided) <= self.cfg.avoid_side_detour * path_length(shortest) else shortest

    def _follow(self, s: TaskState, path: list[tuple[float, float]]) -> tuple[float, float, float]:
        """Pure pursuit: walk forward towards a point ``lookahead`` further along the path."""
        pos = np.array(s.base_xy)
        pts = np.array(path)
        # Closest point on the polyline, then walk lookahead metres further along it.
        best, best_d, best_seg = pts[0], math.inf, 0
        for k in range(len(pts) - 1):
            a, b = pts[k], pts[k + 1]
            ab = b - a
            u = float(np.clip(np.dot(pos - a, ab) / max(np.dot(ab, ab), 1e-9), 0, 1))
            q = a + u * ab
            d = float(np.linalg.norm(pos - q))
            if d < best_d:
                best, best_d, best_seg = q, d, k
        left, p, k = self.cfg.lookahead, best, best_seg
        while k < len(pts) - 1:
            seg = float(np.linalg.norm(pts[k + 1] - p))
            if seg >= left:
                p = p + (pts[k + 1] - p) * (left / max(seg, 1e-9))
                break
            left -= seg
            p, k = pts[k + 1], k + 1
        err = bearing(s, p)
        remaining = float(np.linalg.norm(pts[-1] - best)) + sum(
            float(np.linalg.norm(pts[j + 1] - pts[j])) for j in range(best_seg + 1, len(pts) - 1))
        speed = min(self.v_max, max(self.cfg.min_speed, self.cfg.k_slow * remaining))
        if self.cfg.watch_target > 0:
            watch = bearing(s, self.scene.target.xy)
            if abs(wrap(err - watch)) <= self.cfg.watch_target:
                return self._crab(s, p - pos, speed, watch)
        if abs(err) > self.cfg.turn_in_place:
            speed = 0.0
        else:
            speed *= math.cos(err)
        lat_acc = self.cfg.gait_lat_acc.get(self.spec.gait_name, self.cfg.max_lat_acc)
        w_cap = min(self.w_max, lat_acc / max(speed, 1e-6))
        wz = float(np.clip(self.cfg.k_yaw * err, -w_cap, w_cap))
        return speed * math.cos(s.yaw), speed * math.sin(s.yaw), wz

    def _crab(self, s: TaskState, direction: np.ndarray, speed: float, watch: float) -> tuple[float, float, float]:
        """Walk along world ``direction`` while turning to face the target (bearing ``watch``)."""
        heading_off = wrap(math.atan2(direction[1], direction[0]) - s.yaw)
        if abs(heading_off) > math.pi / 2:
            speed = 0.0                      # not facing the target yet: never walk backwards
        # The body's sideways speed is capped (command_space): slow down rather than let the
        # clamp bend the walking direction towards the heading.
        side = abs(math.sin(heading_off)) * speed
        if side > cs.HIGH[I["vy"]]:
            speed *= cs.HIGH[I["vy"]] / side
        lat_acc = self.cfg.gait_lat_acc.get(self.spec.gait_name, self.cfg.max_lat_acc)
        w_cap = min(self.w_max, lat_acc / max(speed, 1e-6))
        wz = float(np.clip(self.cfg.k_yaw * watch, -w_cap, w_cap))
        d = direction / max(float(np.linalg.norm(direction)), 1e-9)
        return speed * d[0], speed * d[1], wz

    # ------------------------------------------------------------------ families
    def _go_to(self, s: TaskState) -> tuple[float, float, float]:
        tgt = self.scene.target
        if self.path is None:
            planner = self._planner(self.scene.others())
            self.goal = self._standoff_goal(s, tgt, planner)
            if self.scene.family == "go_avoid":
                self.path = self._plan_avoid(s.base_xy, planner, self.goal)
            else:
                self.path = planner.plan(s.base_xy, self.goal)
            self.phase = "walk"
        if self.phase == "walk" and (math.dist(s.base_xy, self.goal) < self.cfg.goal_tol
                                     or surface_dist(s, tgt) < self.cfg.standoff - 0.05):
            self.phase = "face"
        if self.phase == "face":
            return self._face(s, tgt.xy)
        return self._follow(s, self.path)

    _go_avoid = _go_to

    def _standoff_goal(self, s: TaskState, tgt: SceneObject, planner: GridPlanner) -> tuple[float, float]:
        """A free point ``standoff`` from the target's surface, on the side facing the robot if possible."""
        home = math.atan2(s.base_xy[1] - tgt.xy[1], s.base_xy[0] - tgt.xy[0])
        r = tgt.half + self.cfg.standoff
        for k in range(0, 19):
            a = home + (1 if k % 2 else -1) * math.radians(20) * ((k + 1) // 2)
            p = (tgt.xy[0] + r * math.cos(a), tgt.xy[1] + r * math.sin(a))
            if planner.is_free(p):
                return p
        raise ValueError(f"no free stand-off point around the {tgt.label}")

    def _stop(self, s: TaskState) -> tuple[float, float, float]:
        b, v = np.array(s.ball_xy), np.array(s.ball_vel)
        speed = float(np.linalg.norm(v))
        pos = np.array(s.base_xy)
        wz = self._face(s, b)[2]
        near = float(np.linalg.norm(b - pos)) < self.check.cfg.ball_near
        if self.check.ball_touched and near and speed < self.cfg.ball_settle:
            self.phase = "hold"                        # touched, slowing down: chasing would kick it
            return 0.0, 0.0, 0.0
        if speed <= self.cfg.ball_slow:
            if self.check.ball_touched:                # it lies still against the robot: stay
                self.phase = "hold"
                return 0.0, 0.0, wz
            # Walk into the still ball until it is touched.
            self.phase = "touch"
            d = b - pos
            dist = float(np.linalg.norm(d))
            goal = pos + d / max(dist, 1e-9) * max(0.0, dist - self.scene.cfg.ball_radius - self.cfg.nose + self.cfg.ball_contact_push)
            return (*self._toward(pos, goal, cap=min(self.v_max, 0.3)), wz)
        if s.t - self.seen_at < self.cfg.stop_look - 1e-6:   # (5 Hz ticks sum inexactly)
            self.phase = "look"                        # let the history see the ball's drift first
            if self.cfg.stop_look_hold and (self.look_faced or wz == 0.0):
                self.look_faced = True                 # faced once: now keep still
                return 0.0, 0.0, 0.0
            return 0.0, 0.0, wz
        if self.cfg.stop_track_gain > 0:
            return self._stop_track(s, b, wz)
        # Intercept: get onto the ball's line where it passes closest, and wait there facing it.
        # If that point is not reachable in time (or lies behind the ball), take the first point
        # further along the roll that is.
        tau_close = max(0.0, float(np.dot(pos - b, v)) / speed ** 2)
        off_line = abs(float(v[0] * (pos - b)[1] - v[1] * (pos - b)[0])) / speed
        if 0.0 < tau_close < self.cfg.brace_time and off_line < self.cfg.nose + self.scene.cfg.ball_radius:
            self.phase = "brace"
            return 0.0, 0.0, 0.0
        if self.cfg.stop_pursue:
            self.phase = "pursue"
            return (*self._toward(pos, b, cap=self.v_max), wz)
        self.phase = "intercept"
        goal = b + v * self.cfg.intercept_horizon
        for tau in np.arange(tau_close, tau_close + self.cfg.intercept_horizon, 0.1):
            p = b + v * tau
            d = float(np.linalg.norm(p - pos))
            if d < 0.1 or d / self.v_max + self.cfg.intercept_margin <= tau:   # there already, or in time
                goal = p
                break
        if self.cfg.stop_bang_bang > 0:
            return (*self._bang_bang(s, goal), wz)
        return (*self._toward(pos, goal, cap=self.v_max), wz)

    def _bang_bang(self, s: TaskState, goal) -> tuple[float, float]:
        """World velocity towards ``goal`` at one speed per body axis (or none), as stop_bang_bang says."""
        c, sn = math.cos(s.yaw), math.sin(s.yaw)
        d = np.asarray(goal) - np.asarray(s.base_xy)
        fwd, left = c * d[0] + sn * d[1], -sn * d[0] + c * d[1]
        band = self.cfg.stop_bang_bang
        vx = math.copysign(self.v_max, fwd) if abs(fwd) > band else 0.0
        vy = math.copysign(self.v_max, left) if abs(left) > band else 0.0
        return c * vx - sn * vy, sn * vx + c * vy

    def _stop_track(self, s: TaskState, ball, face_wz: float) -> tuple[float, float, float]:
        """Face the ball once, then hold that heading and step sideways towards where it is."""
        if self.hold_yaw is None:
            if face_wz != 0.0:                         # not yet facing it (within face_tol)
                self.phase = "face"
                return 0.0, 0.0, face_wz
            self.hold_yaw = s.yaw
        self.phase = "track"
        c, sn = math.cos(s.yaw), math.sin(s.yaw)
        d = np.asarray(ball) - np.asarray(s.base_xy)
        side = -sn * d[0] + c * d[1]                   # the ball's offset to the robot's left, m
        vy = float(np.clip(self.cfg.stop_track_gain * side, -self.v_max, self.v_max))
        return -sn * vy, c * vy, self._turn(wrap(self.hold_yaw - s.yaw))

    def _toward(self, pos, goal, cap: float) -> tuple[float, float]:
        """World velocity straight at ``goal``, slowing down close to it (holonomic)."""
        d = np.asarray(goal) - pos
        dist = float(np.linalg.norm(d))
        if dist < 0.05:
            return 0.0, 0.0
        speed = min(cap, self.cfg.k_place * dist)
        return float(d[0] / dist * speed), float(d[1] / dist * speed)

    def _distinguish(self, s: TaskState) -> tuple[float, float, float]:
        self.phase = "turn"
        return self._face(s, self.scene.target.xy)

    def _go_through(self, s: TaskState) -> tuple[float, float, float]:
        tgt = self.scene.target
        if self.path is None:
            axis = np.array([math.cos(tgt.yaw), math.sin(tgt.yaw)])
            c = np.array(tgt.xy)
            side = 1.0 if np.dot(np.array(s.base_xy) - c, axis) >= 0 else -1.0   # enter by the nearer end
            half_d = self.scene.cfg.tunnel_depth / 2
            near, far = self.cfg.tunnel_approach
            e_far, e_near = c + side * axis * (half_d + far), c + side * axis * (half_d + near)
            x = c - side * axis * (half_d + self.cfg.tunnel_exit)
            planner = self._planner(self.scene.objects)
            self.path = planner.plan(s.base_xy, tuple(e_far)) + [tuple(e_near), tuple(x)]
            self.goal = tuple(x)
            self.phase = "walk"
        return self._follow(s, self.path)
