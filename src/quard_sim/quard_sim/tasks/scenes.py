"""Seeded scene generator for the five task families (ROS-free).

``make_scene(family, seed)`` draws a robot start pose, the target and the
other objects of one episode as plain data (a ``Scene``); ``Scene.add_to_spec``
turns them into MuJoCo bodies (an ``add_objects`` callback for ``World``) and
``Scene.apply_initial_state`` gives the ball its roll after ``World.reset``.
The same seed always gives the same scene.

Layout: the robot starts near the origin facing a random direction and the
objects lie on a ring around it, at random bearings, so the target is often
outside the head camera's view at the start.  Everything stays inside the
top camera's view (about +-5 m).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import mujoco
import numpy as np

from quard_sim.tasks import vocabulary as V
from quard_sim.tasks.instructions import TaskSpec, render, with_words


@dataclass
class SceneConfig:
    """Sizes and placement ranges of the generated scenes (m, rad, m/s)."""
    start_box: float = 0.5                  # robot start x, y uniform in +-start_box
    object_half: float = 0.15               # go_to / go_avoid objects: half size / radius
    min_gap: float = 1.1                    # minimum distance between object centres
    robot_clearance: float = 1.2            # no object closer than this to the start
    goto_dist: tuple[float, float] = (2.0, 3.8)
    goto_distractors: tuple[int, int] = (2, 3)
    avoid_dist: tuple[float, float] = (3.0, 3.9)
    obstacle_half: tuple[float, float] = (0.25, 0.35)
    obstacle_offset: float = 0.12           # lateral offset of the obstacle from the straight path
    obstacle_height: float = 0.35           # taller than the head camera (~0.30 m): hides the target behind it
    ball_radius: float = 0.14               # big enough not to roll between the front legs
    ball_mass: float = 0.45
    ball_dist: tuple[float, float] = (3.4, 4.2)
    ball_speed: tuple[float, float] = (0.5, 0.9)
    ball_aim: tuple[float, float] = (0.35, 1.2)  # the ball's line misses the start by this (either side),
                                            # so a robot that stands still is rarely hit: it must move
    ball_rolling_friction: float = 0.0005   # m; slows the ball a little (0.025 m/s^2, Scene.ball_roll)
    letter_boxes: tuple[int, int] = (2, 4)
    letter_dist: tuple[float, float] = (1.8, 2.4)
    letter_half: float = 0.2
    letter_min_sep: float = math.radians(45)  # bearing separation of letter boxes seen from the start
    letter_texture_px: int = 128
    tunnel_dist: tuple[float, float] = (2.6, 3.4)
    tunnel_min_gap: float = 2.2
    tunnel_width: float = 0.9               # inner width
    tunnel_depth: float = 0.7               # length along the passage
    tunnel_height: float = 0.65             # inner height of the rectangle; arch springs at this
    tunnel_wall: float = 0.06
    tunnel_yaw_spread: float = math.radians(50)  # passage axis within this of pointing at the robot


@dataclass
class SceneObject:
    """One object of a scene.  ``body`` is its MuJoCo body name."""
    body: str
    role: str                 # target | distractor | obstacle | ball | letter_box | tunnel
    label: str                # vocabulary name: 'red cube', 'red ball', 'letter B', 'obstacle' ...
    shape: str                # cube sphere cylinder capsule | ball | box | rectangle arch triangle
    color: str
    xy: tuple[float, float]
    yaw: float = 0.0
    half: float = 0.15        # half size / radius (m); for tunnels the inner half width
    height: float = 0.3       # full height (m)
    velocity: tuple[float, float] = (0.0, 0.0)   # initial planar velocity (ball only)
    letter: str | None = None

    def __post_init__(self):
        # Plain floats (not numpy scalars), so a scene serialises and compares cleanly.
        self.xy = (float(self.xy[0]), float(self.xy[1]))
        self.velocity = (float(self.velocity[0]), float(self.velocity[1]))
        self.yaw, self.half, self.height = float(self.yaw), float(self.half), float(self.height)

    @property
    def is_target(self) -> bool:
        return self.body.startswith("target_")


@dataclass
class Scene:
    family: str
    seed: int
    split: str
    spec: TaskSpec
    instruction: str
    robot_start: tuple[float, float, float]     # x, y, yaw
    objects: list[SceneObject]
    cfg: SceneConfig = field(default_factory=SceneConfig)

    @property
    def target(self) -> SceneObject:
        return next(o for o in self.objects if o.is_target)

    def others(self) -> list[SceneObject]:
        return [o for o in self.objects if not o.is_target]

    def by_role(self, role: str) -> list[SceneObject]:
        return [o for o in self.objects if o.role == role]

    def ball_roll(self, t) -> np.ndarray:
        """Where the ball is [N, 2] at times ``t`` (s since the episode start) while nothing
        touches it: a straight roll at constant deceleration until it lies still.  A rolling
        solid sphere slows by g * mu_r / (1.4 r) (MuJoCo's rolling friction mu_r; 0.025 m/s^2
        here), within 4 cm of the MuJoCo ball over its first 4 s (test_tasks_scenes.py)."""
        ball = self.by_role("ball")[0]
        v = np.asarray(ball.velocity, dtype=np.float64)
        speed = float(np.linalg.norm(v))
        t = np.clip(np.asarray(t, dtype=np.float64), 0.0, None)
        if speed == 0.0:
            return np.broadcast_to(np.asarray(ball.xy, dtype=np.float64), (len(t), 2)).copy()
        decel = 9.81 * self.cfg.ball_rolling_friction / (1.4 * self.cfg.ball_radius)
        t = np.minimum(t, speed / decel)                  # it lies still from then on
        s = speed * t - 0.5 * decel * t * t
        return np.asarray(ball.xy)[None, :] + (v / speed)[None, :] * s[:, None]

    # ------------------------------------------------------------------ MuJoCo
    def add_to_spec(self, spec: mujoco.MjSpec) -> None:
        """Add this scene's objects to ``spec`` (pass as World(add_objects=scene.add_to_spec))."""
        for obj in self.objects:
            if obj.role == "ball":
                _add_ball(spec, obj, self.cfg)
            elif obj.role == "letter_box":
                _add_letter_box(spec, obj, self.cfg)
            elif obj.role == "tunnel":
                _add_tunnel(spec, obj, self.cfg)
            else:
                _add_primitive(spec, obj)

    def apply_initial_state(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Give the ball its initial roll; call right after World.reset."""
        for obj in self.by_role("ball"):
            bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, obj.body)
            if bid < 0:
                raise KeyError(f"ball body {obj.body!r} is not in the model; was add_to_spec used?")
            dof = model.jnt_dofadr[model.body_jntadr[bid]]
            vx, vy = obj.velocity
            r = self.cfg.ball_radius
            data.qvel[dof:dof + 6] = (vx, vy, 0.0, -vy / r, vx / r, 0.0)   # rolling, not sliding
        mujoco.mj_forward(model, data)


# ---------------------------------------------------------------------- builders
def _rgba(color: str) -> list[float]:
    return list(V.COLORS[color])


def _quat_yaw(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _add_primitive(spec: mujoco.MjSpec, obj: SceneObject) -> None:
    """A static coloured cube / sphere / cylinder / capsule standing on the floor."""
    h = obj.half
    body = spec.worldbody.add_body(name=obj.body, pos=[*obj.xy, obj.height / 2], quat=_quat_yaw(obj.yaw))
    g = mujoco.mjtGeom
    shapes = {
        "cube": (g.mjGEOM_BOX, [h, h, obj.height / 2]),
        "sphere": (g.mjGEOM_SPHERE, [obj.height / 2, 0, 0]),
        "cylinder": (g.mjGEOM_CYLINDER, [h, obj.height / 2, 0]),
        # Upright capsule as tall as the others: a thinner radius leaves room for the straight part.
        "capsule": (g.mjGEOM_CAPSULE, [0.7 * h, obj.height / 2 - 0.7 * h, 0]),
    }
    gtype, size = shapes[obj.shape]
    body.add_geom(name=f"{obj.body}_geom", type=gtype, size=size, rgba=_rgba(obj.color), group=0)


def _add_ball(spec: mujoco.MjSpec, obj: SceneObject, cfg: SceneConfig) -> None:
    body = spec.worldbody.add_body(name=obj.body, pos=[*obj.xy, cfg.ball_radius + 0.001])
    body.add_freejoint(name=f"{obj.body}_free")
    # condim 6 enables rolling friction, so the ball slows down instead of rolling forever.
    body.add_geom(name=f"{obj.body}_geom", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                  size=[cfg.ball_radius, 0, 0], mass=cfg.ball_mass, rgba=_rgba(obj.color), group=0,
                  condim=6, friction=[0.8, 0.005, cfg.ball_rolling_friction])


def letter_texture(letter: str, px: int = 128) -> np.ndarray:
    """A light square with a big dark letter, drawn with OpenCV (H, W, 3 uint8)."""
    img = np.full((px, px, 3), (235, 225, 200), np.uint8)
    cv2.rectangle(img, (2, 2), (px - 3, px - 3), (60, 60, 60), max(1, px // 40))
    font, scale, thick = cv2.FONT_HERSHEY_DUPLEX, px / 32.0, max(2, px // 12)
    (w, h), _ = cv2.getTextSize(letter, font, scale, thick)
    cv2.putText(img, letter, ((px - w) // 2, (px + h) // 2), font, scale, (20, 20, 20), thick, cv2.LINE_AA)
    return img


def _add_letter_box(spec: mujoco.MjSpec, obj: SceneObject, cfg: SceneConfig) -> None:
    """A static box printed with its letter: a cube texture from one square image repeats it on every face."""
    img = letter_texture(obj.letter, cfg.letter_texture_px)
    tex = spec.add_texture(name=f"{obj.body}_tex", type=mujoco.mjtTexture.mjTEXTURE_CUBE,
                           width=img.shape[1], height=img.shape[0], nchannel=3)
    tex.data = img.tobytes()
    mat = spec.add_material(name=f"{obj.body}_mat")
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    h = obj.half
    body = spec.worldbody.add_body(name=obj.body, pos=[*obj.xy, h], quat=_quat_yaw(obj.yaw))
    body.add_geom(name=f"{obj.body}_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[h, h, h],
                  material=mat.name, group=0)


def tunnel_pieces(obj: SceneObject, cfg: SceneConfig) -> list[tuple[tuple[float, float, float], float, tuple[float, float, float]]]:
    """Boxes of a tunnel in its own frame: (centre xyz, roll about the passage axis x, half sizes).

    The passage runs along the tunnel's local x axis; walls stand at +-y.
    """
    d, t, w = cfg.tunnel_depth / 2, cfg.tunnel_wall / 2, obj.half
    hgt = cfg.tunnel_height
    if obj.shape == "rectangle":
        return [((0, w + t, hgt / 2), 0.0, (d, t, hgt / 2)),
                ((0, -w - t, hgt / 2), 0.0, (d, t, hgt / 2)),
                ((0, 0, hgt + t), 0.0, (d, w + 2 * t, t))]
    if obj.shape == "arch":
        spring = hgt * 0.7                           # walls up to here, then a half circle
        pieces = [((0, w + t, spring / 2), 0.0, (d, t, spring / 2)),
                  ((0, -w - t, spring / 2), 0.0, (d, t, spring / 2))]
        n, r = 7, w + t
        seg = math.pi * r / n / 2 + 0.01
        for i in range(n):
            a = math.pi * (i + 0.5) / n               # 0..pi across the top
            pieces.append(((0, r * math.cos(a), spring + r * math.sin(a)), a - math.pi / 2, (d, seg, t)))
        return pieces
    if obj.shape == "triangle":
        base = w + 0.25                              # wide at the floor so the robot fits under
        apex = hgt * 1.5
        length = math.hypot(base, apex)
        ang = math.atan2(apex, base)
        return [((0, base / 2, apex / 2), ang, (d, t, length / 2)),
                ((0, -base / 2, apex / 2), -ang, (d, t, length / 2))]
    raise ValueError(f"unknown tunnel shape {obj.shape!r}; known: {V.TUNNEL_SHAPES.all}")


def _add_tunnel(spec: mujoco.MjSpec, obj: SceneObject, cfg: SceneConfig) -> None:
    body = spec.worldbody.add_body(name=obj.body, pos=[*obj.xy, 0.0], quat=_quat_yaw(obj.yaw))
    for i, (pos, roll, half) in enumerate(tunnel_pieces(obj, cfg)):
        body.add_geom(name=f"{obj.body}_g{i}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(pos),
                      quat=[math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0], size=list(half),
                      rgba=_rgba(obj.color), group=0)


# ---------------------------------------------------------------------- sampling
def _slug(label: str) -> str:
    return label.replace(" ", "_")


def _polar(origin, dist, bearing) -> tuple[float, float]:
    return (origin[0] + dist * math.cos(bearing), origin[1] + dist * math.sin(bearing))


def _free_spot(rng, origin, dist_range, placed, min_gap, clearance, tries=200):
    """A point at a random bearing and distance from ``origin`` away from everything placed."""
    for _ in range(tries):
        p = _polar(origin, rng.uniform(*dist_range), rng.uniform(-math.pi, math.pi))
        if math.dist(p, origin) >= clearance and all(math.dist(p, q) >= min_gap for q in placed):
            return p
    raise RuntimeError("could not place an object; the scene config is too crowded")


def _other_labels(rng, pool, exclude, n):
    """n distinct labels from ``pool`` that differ from every label in ``exclude``."""
    choices = [x for x in pool if x not in exclude]
    return [choices[i] for i in rng.permutation(len(choices))[:n]]


def make_scene(family: str, seed: int, split: str = "seen", target: str | None = None,
               spec: TaskSpec | None = None, cfg: SceneConfig | None = None,
               instruction: str | None = None) -> Scene:
    """A seeded scene of ``family``.

    ``target`` picks the target (else it is drawn from ``split``); ``spec`` fixes
    target, speed and gait at once (e.g. from a parsed instruction).  Speed and
    gait words are drawn when not given; the instruction is rendered with a
    template of ``split`` unless ``instruction`` is passed.
    """
    V.check_family(family)
    if split not in V.SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {V.SPLITS}")
    try:
        seed = int(seed)
    except (TypeError, ValueError) as err:
        raise ValueError(f"seed must be an integer, got {seed!r}") from err
    cfg = cfg or SceneConfig()
    rng = np.random.default_rng([seed, V.FAMILIES.index(family)])
    if spec is not None:
        if spec.family != family:
            raise ValueError(f"spec is for {spec.family}, not {family}")
        target = spec.target
    if target is None:
        pool = V.targets(family, split)
        target = pool[int(rng.integers(len(pool)))]
    elif target not in V.TARGETS[family].all:
        raise ValueError(f"{target!r} is not a {family} target; known: {', '.join(V.TARGETS[family].all)}")
    if spec is None:
        spec = TaskSpec(family, target,
                        speed=list(V.SPEED_WORDS)[int(rng.integers(len(V.SPEED_WORDS)))],
                        gait=list(V.GAIT_WORDS)[int(rng.integers(len(V.GAIT_WORDS)))])
    start = (rng.uniform(-cfg.start_box, cfg.start_box), rng.uniform(-cfg.start_box, cfg.start_box),
             rng.uniform(-math.pi, math.pi))
    origin = start[:2]
    # Distractors come from the seen pool in seen scenes, from everything in held-out ones.
    pool_split = "seen" if split == "seen" else None

    def pool_of(fam):
        return V.TARGETS[fam].seen if pool_split else V.TARGETS[fam].all

    objs: list[SceneObject] = []
    if family in ("go_to", "go_avoid"):
        color, shape = target.split(" ")
        dist = cfg.goto_dist if family == "go_to" else cfg.avoid_dist
        tp = _free_spot(rng, origin, dist, [], cfg.min_gap, cfg.robot_clearance)
        objs.append(SceneObject("target_" + _slug(target), "target", target, shape, color, tp,
                                yaw=rng.uniform(-math.pi, math.pi), half=cfg.object_half, height=2 * cfg.object_half))
        placed = [tp]
        if family == "go_avoid":
            # The obstacle sits on the straight line start -> target, a little off centre.
            d = np.subtract(tp, origin)
            n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
            op = tuple(np.add(origin, 0.5 * d) + n * rng.uniform(-cfg.obstacle_offset, cfg.obstacle_offset))
            ohalf = rng.uniform(*cfg.obstacle_half)
            objs.append(SceneObject("obstacle", "obstacle", "obstacle",
                                    V.OBSTACLE_SHAPES[int(rng.integers(len(V.OBSTACLE_SHAPES)))],
                                    V.OBSTACLE_COLORS[int(rng.integers(len(V.OBSTACLE_COLORS)))],
                                    op, yaw=rng.uniform(-math.pi, math.pi), half=ohalf, height=cfg.obstacle_height))
            placed.append(op)
            n_distr = 1
        else:
            n_distr = int(rng.integers(cfg.goto_distractors[0], cfg.goto_distractors[1] + 1))
        for i, label in enumerate(_other_labels(rng, pool_of(family), {target}, n_distr)):
            p = _free_spot(rng, origin, (cfg.goto_dist[0], cfg.avoid_dist[1]), placed, cfg.min_gap,
                           cfg.robot_clearance)
            placed.append(p)
            c, s = label.split(" ")
            objs.append(SceneObject(f"distractor{i}_{_slug(label)}", "distractor", label, s, c, p,
                                    yaw=rng.uniform(-math.pi, math.pi), half=cfg.object_half,
                                    height=2 * cfg.object_half))
    elif family == "stop":
        color = target.split(" ")[0]
        bearing = rng.uniform(-math.pi, math.pi)
        bp = _polar(origin, rng.uniform(*cfg.ball_dist), bearing)
        speed = rng.uniform(*cfg.ball_speed)
        # Never more of a miss than the robot can make up at its speed word (with 30 % to spare):
        # it must step sideways by about miss - 0.25 m before the ball arrives.
        arrive = math.dist(bp, origin) / speed
        most = min(cfg.ball_aim[1], 0.25 + 0.7 * spec.speed_mps * arrive)
        miss = rng.uniform(cfg.ball_aim[0], most) * rng.choice([-1.0, 1.0])
        aim = np.add(origin, miss * np.array([-math.sin(bearing), math.cos(bearing)]))
        u = (aim - np.array(bp)) / np.linalg.norm(aim - np.array(bp))
        v = tuple(u * speed)
        objs.append(SceneObject("target_" + _slug(target), "ball", target, "ball", color, bp,
                                half=cfg.ball_radius, height=2 * cfg.ball_radius, velocity=v))
    elif family == "distinguish":
        letter = target.split(" ")[1]
        n = int(rng.integers(cfg.letter_boxes[0], cfg.letter_boxes[1] + 1))
        letters = [letter] + [x.split(" ")[1] for x in _other_labels(rng, pool_of(family), {target}, n - 1)]
        bearings: list[float] = []
        while len(bearings) < n:        # bearings well apart, so "facing a box" is unambiguous
            b = rng.uniform(-math.pi, math.pi)
            if all(abs(math.remainder(b - o, 2 * math.pi)) >= cfg.letter_min_sep for o in bearings):
                bearings.append(b)
        for i, (x, b) in enumerate(zip(letters, bearings)):
            p = _polar(origin, rng.uniform(*cfg.letter_dist), b)
            name = ("target_" if i == 0 else f"box{i}_") + f"letter_{x}"
            # A cube texture reads the right way round on the box's -y face only: turn that face
            # (local -y points along yaw - pi/2, which must be b + pi) towards the robot's start.
            objs.append(SceneObject(name, "letter_box", f"letter {x}", "box", "white", p,
                                    yaw=b - math.pi / 2, half=cfg.letter_half, height=2 * cfg.letter_half, letter=x))
    elif family == "go_through":
        color, shape = target.split(" ")[:2]
        # The other tunnel differs in colour AND shape.
        others = [t for t in pool_of(family) if t.split(" ")[0] != color and t.split(" ")[1] != shape]
        other = others[int(rng.integers(len(others)))]
        placed: list[tuple[float, float]] = []
        for i, label in enumerate([target, other]):
            p = _free_spot(rng, origin, cfg.tunnel_dist, placed, cfg.tunnel_min_gap, cfg.robot_clearance)
            placed.append(p)
            to_robot = math.atan2(origin[1] - p[1], origin[0] - p[0])
            yaw = to_robot + rng.uniform(-cfg.tunnel_yaw_spread, cfg.tunnel_yaw_spread)
            c, s = label.split(" ")[:2]
            objs.append(SceneObject(("target_" if i == 0 else "other_") + _slug(label), "tunnel", label, s, c, p,
                                    yaw=yaw, half=cfg.tunnel_width / 2, height=cfg.tunnel_height))
    text = instruction if instruction is not None else render(spec, split, rng=rng)
    return Scene(family=family, seed=seed, split=split, spec=spec, instruction=text,
                 robot_start=(float(start[0]), float(start[1]), float(start[2])), objects=objs, cfg=cfg)


def episode_scene(family: str, seed: int, split: str = "seen", target: str | None = None, gait: str = "",
                  cfg: SceneConfig | None = None) -> Scene:
    """The scene of an episode started as ``Episode.reset(family, seed, target, split, gait)``
    (and ``germ collect``): drawn from the seed, then redrawn with ``gait`` in place of the
    drawn gait word.  Training regenerates a bag's scene with it (data/grounding_labels.py)."""
    scene = make_scene(family, seed, split=split, target=target, cfg=cfg)
    if gait and gait != scene.spec.gait:
        scene = make_scene(family, seed, split=split, spec=with_words(scene.spec, gait=gait), cfg=cfg)
    return scene


def scene_from_instruction(text: str, seed: int, cfg: SceneConfig | None = None) -> Scene:
    """Parse ``text`` and build a scene for it (its split follows the target)."""
    from quard_sim.tasks.instructions import parse
    spec = parse(text)
    return make_scene(spec.family, seed, split=spec.split, spec=spec, cfg=cfg, instruction=text)
