"""Scene generator: seeded, per-family layout rules, MuJoCo objects."""
import math

import mujoco
import numpy as np
import pytest

from quard_sim.tasks import vocabulary as V
from quard_sim.tasks.instructions import TaskSpec, parse
from quard_sim.tasks.scenes import SceneConfig, letter_texture, make_scene, scene_from_instruction
from quard_sim.tasks.success import TaskState, bearing


def cross2(a, b) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


@pytest.mark.parametrize("family", V.FAMILIES)
def test_same_seed_same_scene_other_seed_other_scene(family):
    a, b, c = make_scene(family, 7), make_scene(family, 7), make_scene(family, 8)
    assert a == b
    assert a.robot_start != c.robot_start
    assert parse(a.instruction) == a.spec


@pytest.mark.parametrize("family", V.FAMILIES)
def test_objects_are_apart_and_off_the_start(family):
    cfg = SceneConfig()
    for seed in range(15):
        s = make_scene(family, seed)
        xy = [o.xy for o in s.objects]
        assert sum(o.body.startswith("target") for o in s.objects) == 1
        for i, p in enumerate(xy):
            assert math.dist(p, s.robot_start[:2]) >= cfg.robot_clearance * 0.99 or family == "go_avoid"
            assert max(abs(p[0]), abs(p[1])) < 5.0          # inside the top camera's view
            for q in xy[i + 1:]:
                assert math.dist(p, q) > 0.5


def test_target_is_often_out_of_view_at_the_start():
    half_fov = math.radians(37.5)
    out = []
    for family in V.FAMILIES:
        for seed in range(20):
            s = make_scene(family, seed)
            st = TaskState(t=0, base_xy=s.robot_start[:2], yaw=s.robot_start[2])
            out.append(abs(bearing(st, s.target.xy)) > half_fov)
    assert 0.3 < np.mean(out) < 0.95


def test_family_specific_layouts():
    cfg = SceneConfig()
    for seed in range(10):
        s = make_scene("go_to", seed)
        labels = [o.label for o in s.others()]
        assert cfg.goto_distractors[0] <= len(labels) <= cfg.goto_distractors[1]
        assert s.target.label not in labels and all(l in V.TARGETS["go_to"].seen for l in labels)

        s = make_scene("go_avoid", seed)
        (obs,) = s.by_role("obstacle")
        a, b = np.array(s.robot_start[:2]), np.array(s.target.xy)
        u = (b - a) / np.linalg.norm(b - a)
        along, across = np.dot(np.array(obs.xy) - a, u), cross2(u, np.array(obs.xy) - a)
        assert 0.3 * np.linalg.norm(b - a) < along < 0.7 * np.linalg.norm(b - a)
        assert abs(across) <= cfg.obstacle_offset + 1e-9

        s = make_scene("stop", seed)
        ball = s.target
        v = np.array(ball.velocity)
        to_robot = np.array(s.robot_start[:2]) - np.array(ball.xy)
        assert cfg.ball_speed[0] <= np.linalg.norm(v) <= cfg.ball_speed[1]
        # The ball's line misses the robot's start by ball_aim (so standing still rarely stops it).
        assert cfg.ball_aim[0] - 1e-6 <= abs(cross2(v / np.linalg.norm(v), to_robot)) <= cfg.ball_aim[1] + 1e-6
        assert np.dot(v, to_robot) > 0

        s = make_scene("distinguish", seed)
        letters = [o.letter for o in s.objects]
        assert cfg.letter_boxes[0] <= len(letters) <= cfg.letter_boxes[1] == 4
        assert len(set(letters)) == len(letters) and s.target.label == s.spec.target
        for box in s.objects:   # the readable (-y) face of each letter box looks at the robot's start
            face = np.array([math.sin(box.yaw), -math.cos(box.yaw)])
            to_start = np.array(s.robot_start[:2]) - np.array(box.xy)
            assert np.dot(face, to_start / np.linalg.norm(to_start)) > 0.99

        s = make_scene("go_through", seed)
        t, o = s.by_role("tunnel")
        assert t.color != o.color and t.shape != o.shape
        assert t.label == s.spec.target


def test_held_out_split_and_explicit_target():
    s = make_scene("go_to", 3, split="held_out")
    assert s.target.label in V.TARGETS["go_to"].held_out
    s = make_scene("go_through", 3, target="blue arch tunnel")
    assert s.target.label == "blue arch tunnel"
    s = scene_from_instruction("Catch the rolling orange ball quickly using a pronking gait.", seed=1)
    assert s.spec == TaskSpec("stop", "orange ball", "quickly", "pronking") and s.split == "held_out"
    with pytest.raises(ValueError, match="not a go_to target"):
        make_scene("go_to", 0, target="letter A")
    with pytest.raises(ValueError, match="family"):
        make_scene("fly", 0)
    with pytest.raises(ValueError, match="split"):
        make_scene("go_to", 0, split="test")
    with pytest.raises(ValueError, match="seed"):
        make_scene("go_to", "abc")


def test_letter_textures_show_their_letter():
    a, b = letter_texture("A"), letter_texture("B")
    assert a.shape == (128, 128, 3) and a.dtype == np.uint8
    centre = (slice(32, 96), slice(32, 96))
    assert a[centre].mean() < 200 < a[8:14, 8:120].mean()     # dark letter on a light card
    assert np.abs(a.astype(int) - b.astype(int)).sum() > 1000


@pytest.mark.parametrize("family", V.FAMILIES)
def test_add_to_spec_compiles_and_the_ball_rolls(family):
    s = make_scene(family, 2)
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[10, 10, 0.1])
    s.add_to_spec(spec)
    m = spec.compile()
    d = mujoco.MjData(m)
    for o in s.objects:
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, o.body) >= 0
    s.apply_initial_state(m, d)
    if family == "stop":
        bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, s.target.body)
        start = d.xpos[bid][:2].copy()
        for _ in range(500):
            mujoco.mj_step(m, d)
        moved = d.xpos[bid][:2] - start
        v = np.array(s.target.velocity)
        assert np.dot(moved, v / np.linalg.norm(v)) > 0.8 * np.linalg.norm(v)   # ~1 s of rolling
    if family == "distinguish":
        assert m.ntex == len(s.objects)
    if family == "go_through":
        assert m.ngeom > 1 + 2 * 3


@pytest.mark.parametrize("split", V.SPLITS)
def test_every_target_of_every_family_compiles(split):
    for family in V.FAMILIES:
        for k, target in enumerate(V.targets(family, split)):
            s = make_scene(family, k, split=split, target=target)
            spec = mujoco.MjSpec()
            s.add_to_spec(spec)
            m = spec.compile()
            assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, s.target.body) >= 0


def test_ball_roll_follows_the_mujoco_ball():
    """The stop ball's grounding labels come from Scene.ball_roll: it must be where MuJoCo's ball
    is (the robot stands; the ball's line misses the start by 0.35 m or more)."""
    from quard_sim.tasks.episode import Episode, EpisodeConfig

    ep = Episode(EpisodeConfig(image_size=(32, 32)))
    for seed in (0, 1, 5):
        scene = ep.reset("stop", seed=seed)
        w, t0 = ep.world, ep.world.time
        times, true_xy = [], []
        for _ in range(20):                       # 4 s
            w.step(int(round(0.2 / w.dt)))
            times.append(w.time - t0)
            true_xy.append(ep.task_state().ball_xy)
        err = np.linalg.norm(scene.ball_roll(times) - np.array(true_xy), axis=1)
        assert err.max() < 0.04, (seed, err.round(3))
        straight = np.linalg.norm(np.array(scene.target.xy) + np.outer(times, scene.target.velocity) - true_xy, axis=1)
        assert straight[-1] > 0.15                 # it does slow down: a constant speed would be off
    ep.world.close()
    still = make_scene("stop", 0)
    far = still.ball_roll([1e4, 2e4])
    assert np.allclose(far[0], far[1])              # and it comes to rest
