"""Grounding labels: the named target's place per step frame, from the regenerated scene and /odom."""
from __future__ import annotations

import math

import numpy as np
import pytest

from germ_policy.collect import CollectConfig, collect
from germ_policy.data import episode_bag as eb
from germ_policy.data.dataset import EpisodeDataset
from germ_policy.data.grounding_labels import (BALL_CONTACT_M, PASS_CENTRE, PASS_LEFT, PASS_RIGHT, UNKNOWN,
                                              ball_pass_sides, place_classes, target_xy)
from quard_sim.tasks.scenes import episode_scene, make_scene

from episode_fixtures import write_episode

SPIN = 2 * math.pi / 300   # rad per 50 Hz tick: a full turn in 6 s, 12 deg between 5 Hz steps


def test_place_classes_split_the_camera_view():
    deg = np.radians([0.0, 9.9, -9.9, 10.5, 37.0, -10.5, -37.0, 38.0, -38.0, 180.0, -179.0])
    assert place_classes(deg).tolist() == [2, 2, 2, 1, 1, 3, 3, 0, 0, 0, 0]


def test_labels_follow_the_robot_turning_in_its_regenerated_scene(tmp_path):
    scene = episode_scene("go_to", 11)
    write_episode(tmp_path, "turning", family="go_to", seed=11, instruction=scene.instruction,
                  seconds=6.0, spin=SPIN)
    ds = EpisodeDataset(tmp_path, progress=False, target_places=True, history=3)
    tx, ty = scene.target.xy
    seen = set()
    for i in range(len(ds)):
        s = ds[i]
        steps = np.clip(np.arange(s["step"] - 2, s["step"] + 1), 0, None)   # the 3 state frames' steps
        yaw = SPIN * 10 * steps              # step k's frame is camera frame 2k, at tick 10k
        rel = np.degrees(np.arctan2(ty, tx) - yaw)
        rel = (rel + 180.0) % 360.0 - 180.0
        want = np.where(np.abs(rel) > 37.5, 0, np.where(rel > 10, 1, np.where(rel >= -10, 2, 3)))
        assert s["target_place"].tolist() == want.tolist(), (s["step"], rel)
        seen.update(want.tolist())
    assert seen == {0, 1, 2, 3}   # a full turn passes the target through the whole view
    per_step = np.degrees(np.arctan2(ty, tx) - SPIN * 10 * np.arange(30))
    assert ds.episode_places(0).tolist() == place_classes(np.radians((per_step + 180) % 360 - 180)).tolist()


def test_episodes_whose_scene_cannot_be_regenerated_get_no_labels(tmp_path):
    scene = episode_scene("go_to", 11)
    write_episode(tmp_path, "other_seed", family="go_to", seed=12, instruction=scene.instruction)  # no such scene
    ds = EpisodeDataset(tmp_path, progress=False, target_places=True)
    assert len(ds) == 10
    assert all(ds[i]["target_place"].eq(UNKNOWN).all() for i in range(len(ds)))
    assert "target_place" not in EpisodeDataset(tmp_path, progress=False)[0]   # off by default
    with pytest.raises(ValueError, match="target_places=True"):
        EpisodeDataset(tmp_path, progress=False).episode_places(0)


@pytest.mark.parametrize("seed", [3, 4])
def test_collected_bags_regenerate_the_scene_the_collector_ran(tmp_path, seed):
    """A gait given to the collector redraws the scene; the labels must follow that redraw."""
    cfg = CollectConfig(families=("distinguish",), episodes=1, seed=seed, driver="expert", out=tmp_path,
                        image_size=48, max_seconds=1.0, workers=1, gaits=("trotting",))
    (res,) = collect(cfg, progress=False)
    with eb.EpisodeBagReader(tmp_path / res["episode_id"]) as r:
        meta = r.meta
    live = episode_scene("distinguish", seed, gait="trotting")
    assert make_scene("distinguish", seed).target.xy != pytest.approx(live.target.xy)   # drawn: bounding
    assert target_xy(meta.family, meta.seed, meta.instruction) == pytest.approx(live.target.xy)
    x0, y0, yaw0 = live.robot_start
    b = math.atan2(live.target.xy[1] - y0, live.target.xy[0] - x0) - yaw0
    first = EpisodeDataset(tmp_path, progress=False, target_places=True)[0]["target_place"]
    assert first.tolist() == [int(place_classes(math.atan2(math.sin(b), math.cos(b))))] * 6


def test_the_stop_ball_is_placed_where_it_has_rolled_until_the_robot_comes_near(tmp_path):
    """Seed 24's ball comes within 0.6 m of the origin after 6 s, where the fixture's robot spins
    (to the right: the ball's place then differs from its start's on 8 of those 30 frames)."""
    scene = episode_scene("stop", 24)
    write_episode(tmp_path, "ball", family="stop", seed=24, instruction=scene.instruction, seconds=8.0, spin=-SPIN)
    places = EpisodeDataset(tmp_path, progress=False, target_places=True).episode_places(0)
    t = 0.2 * np.arange(40)                   # step k's frame: camera frame 2k, 0.2 k s after the start
    xy = scene.ball_roll(t)
    rel = np.arctan2(xy[:, 1], xy[:, 0]) + SPIN * 50 * t
    want = place_classes(np.arctan2(np.sin(rel), np.cos(rel)))
    near = int(np.argmax(np.hypot(xy[:, 0], xy[:, 1]) < BALL_CONTACT_M))
    assert near == 30
    assert places[:near].tolist() == want[:near].tolist()
    assert set(want[:near].tolist()) == {0, 1, 2, 3}      # the spin sweeps the ball through the view
    assert (places[near:] == UNKNOWN).all()               # it may have been touched: no label
    # The ball's start is not where it is: a label from the static start point differs.
    still = np.arctan2(scene.target.xy[1], scene.target.xy[0]) + SPIN * 50 * t[:near]
    assert place_classes(np.arctan2(np.sin(still), np.cos(still))).tolist() != places[:near].tolist()


def _standing(x, y, yaw, seconds=6.0):
    """Frame stamps at 5 Hz and one odometry pose (a robot standing still), ns."""
    frame_t = (np.arange(0.0, seconds, 0.2) * 1e9).astype(np.int64)
    pose = np.array([[x, y, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]])
    return frame_t, np.zeros(1, dtype=np.int64), pose


@pytest.mark.parametrize("offset, side", [(0.5, PASS_LEFT), (0.25, PASS_LEFT), (0.15, PASS_CENTRE),
                                          (-0.15, PASS_CENTRE), (-0.5, PASS_RIGHT)])
def test_the_ball_passes_on_the_side_its_line_misses_the_robot(offset, side):
    """A robot 0.5 m to the left of the ball's line (looking along the roll) faces the coming ball
    with the line on its left hand, and the other way round; within 0.2 m it passes through the
    robot; once the ball is level with it, or out of view, no label."""
    scene = episode_scene("stop", 24)
    ball = scene.by_role("ball")[0]
    u = np.asarray(ball.velocity) / np.linalg.norm(ball.velocity)
    n = np.array([-u[1], u[0]])                          # the line's left, looking along the roll
    p0 = np.asarray(ball.xy)
    roll = float(np.linalg.norm(scene.ball_roll([3.0])[0] - p0))   # where the ball is after 3 s
    base = p0 + roll * u + offset * n
    yaw = math.atan2(*(p0 - base)[::-1])                 # facing the ball's start
    frame_t, odom_t, pose = _standing(*base, yaw)
    labels = ball_pass_sides("stop", 24, scene.instruction, frame_t, odom_t, pose, start_t=0)
    t = frame_t * 1e-9
    ahead = (base - scene.ball_roll(t)) @ u > 0
    assert ahead[0] and not ahead[-1]
    assert (labels[ahead][:5] == side).all()             # the first frames: in view, coming
    assert set(labels[ahead].tolist()) <= {side, UNKNOWN}
    assert (labels[~ahead] == UNKNOWN).all()             # past the robot: nothing to step to
    away, _, pose_away = _standing(*base, yaw + math.pi)
    assert (ball_pass_sides("stop", 24, scene.instruction, away, odom_t, pose_away, 0) == UNKNOWN).all()
    other = episode_scene("go_to", 11)
    assert (ball_pass_sides("go_to", 11, other.instruction, frame_t, odom_t, pose, 0) == UNKNOWN).all()


def test_samples_carry_where_the_ball_will_pass_seen_from_their_current_frame(tmp_path):
    """The dataset's ``ball_pass`` is the current frame's pass side, left and right swapped in the
    mirrored copy; the fixture's robot spins at the origin (yaw -SPIN per tick), so the side of
    the fixed line changes as it turns, and a go_to sample has none."""
    scene = episode_scene("stop", 24)
    write_episode(tmp_path, "ball", family="stop", seed=24, instruction=scene.instruction, seconds=8.0, spin=-SPIN)
    other = episode_scene("go_to", 11)
    write_episode(tmp_path, "goto", family="go_to", seed=11, instruction=other.instruction, seconds=2.0)
    ds = EpisodeDataset(tmp_path, progress=False, target_places=True, mirror_families=("stop",))
    ball = next(i for i, e in enumerate(ds.episodes) if e.meta["family"] == "stop")
    t = 0.2 * np.arange(40)
    xy, yaw = scene.ball_roll(t), -SPIN * 50 * t
    u = np.asarray(scene.by_role("ball")[0].velocity) / np.linalg.norm(scene.by_role("ball")[0].velocity)
    closest = xy - (xy @ u)[:, None] * u[None, :]            # the line's point nearest the origin
    side = -np.sin(yaw) * closest[:, 0] + np.cos(yaw) * closest[:, 1]
    recorded, mirrored = {}, {}
    for i in range(len(ds)):
        s = ds[i]
        if ds.locate(i)[0] == ball:
            (mirrored if s["mirrored"] else recorded)[s["step"]] = int(s["ball_pass"])
        else:
            assert int(s["ball_pass"]) == UNKNOWN
    labelled = [k for k, v in recorded.items() if v != UNKNOWN]
    assert len(labelled) >= 3
    for k in labelled:
        assert recorded[k] == (PASS_LEFT if side[k] > 0.2 else PASS_RIGHT if side[k] < -0.2 else PASS_CENTRE)
    swap = {PASS_LEFT: PASS_RIGHT, PASS_RIGHT: PASS_LEFT, PASS_CENTRE: PASS_CENTRE, UNKNOWN: UNKNOWN}
    assert mirrored == {k: swap[v] for k, v in recorded.items()}


def test_other_objects_are_named_in_the_episodes_own_words():
    """Every nameable other object (not the obstacle, none in stop) gets the instruction with only
    its name in place of the target's, and parses back to it."""
    from germ_policy.data.grounding_labels import named_others
    from quard_sim.tasks.instructions import parse
    for family, seed in (("go_to", 11), ("go_avoid", 5), ("distinguish", 2), ("go_through", 1)):
        scene = episode_scene(family, seed)
        others = named_others(family, seed, scene.instruction)
        want = [o for o in scene.objects if not o.is_target and o.role != "obstacle"]
        assert len(others) == len(want) >= 1
        for (text, xy), o in zip(others, want):
            assert xy == o.xy and parse(text).target == o.label and parse(text).family == family
            assert text.replace(o.label, scene.target.label) == scene.instruction
    stop = episode_scene("stop", 24)
    assert named_others("stop", 24, stop.instruction) == []
    assert named_others("go_to", 12, episode_scene("go_to", 11).instruction) == []   # no such scene


def test_samples_name_another_object_and_where_it_is_in_the_current_frame(tmp_path):
    """``named_others``: each step names one of the scene's other objects in turn, labelled with its
    place in the step's current frame (left and right swapped in a mirrored copy); stop has none."""
    scene = episode_scene("go_to", 11)
    write_episode(tmp_path, "turning", family="go_to", seed=11, instruction=scene.instruction,
                  seconds=6.0, spin=SPIN)
    stop = episode_scene("stop", 24)
    write_episode(tmp_path, "ball", family="stop", seed=24, instruction=stop.instruction, seconds=2.0)
    ds = EpisodeDataset(tmp_path, progress=False, target_places=True, named_others=True, history=3,
                        mirror_families=("go_to",))
    others = [o for o in scene.objects if o.role == "distractor"]
    seen = set()
    for i in range(len(ds)):
        s = ds[i]
        if s["instruction"] == stop.instruction:
            assert s["other_instruction"] == "" and int(s["other_place"]) == UNKNOWN
            continue
        o = others[s["step"] % len(others)]
        assert s["other_instruction"] == scene.instruction.replace(scene.target.label, o.label)
        rel = math.degrees(math.atan2(o.xy[1], o.xy[0]) - SPIN * 10 * s["step"])
        want = int(place_classes(np.radians([(rel + 180.0) % 360.0 - 180.0]))[0])
        if s["mirrored"]:
            want = {1: 3, 3: 1}.get(want, want)
        assert int(s["other_place"]) == want
        seen.add(want)
    assert seen == {0, 1, 2, 3}
    assert "other_instruction" not in EpisodeDataset(tmp_path, progress=False, target_places=True)[0]
    with pytest.raises(ValueError, match="named_others needs target_places"):
        EpisodeDataset(tmp_path, progress=False, named_others=True)
