"""Mirrored samples: the flipped frame is the mirrored scene's view, and its command and labels follow."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from germ_policy import action_tokenizer
from germ_policy.data import episode_bag as eb
from germ_policy.data.dataset import EpisodeDataset
from germ_policy.data.mirror import MIRROR_FAMILIES, mirror_commands, mirror_frames, mirror_places
from low_level_ctrl import command_space as cs

from episode_fixtures import write_episode

VY, WZ = cs.INDEX["vy"], cs.INDEX["wz"]


def test_mirrored_commands_negate_the_lateral_velocity_and_the_yaw_rate():
    rng = np.random.default_rng(0)
    cmds = cs.LOW + rng.random((50, cs.DIM)) * (cs.HIGH - cs.LOW)
    m = mirror_commands(cmds)
    assert np.array_equal(m[:, [VY, WZ]], -cmds[:, [VY, WZ]])
    others = [i for i in range(cs.DIM) if i not in (VY, WZ)]
    assert np.array_equal(m[:, others], cmds[:, others])
    assert np.array_equal(mirror_commands(m), cmds)
    # Both ranges are symmetric: the mirrored bin is the recorded one counted from the other end.
    bins, mbins = action_tokenizer.encode(cmds), action_tokenizer.encode(m)
    assert np.array_equal(mbins[:, [VY, WZ]], action_tokenizer.NUM_BINS - 1 - bins[:, [VY, WZ]])
    with pytest.raises(ValueError, match="shape"):
        mirror_commands(np.zeros(5))


def test_mirrored_places_swap_left_and_right():
    # out of view, left, centre, right, unknown
    assert mirror_places([0, 1, 2, 3, -1]).tolist() == [0, 3, 2, 1, -1]
    frames = np.arange(2 * 3 * 4 * 3).reshape(2, 3, 4, 3)
    assert np.array_equal(mirror_frames(frames)[:, :, 0], frames[:, :, -1])
    with pytest.raises(ValueError, match="shape"):
        mirror_frames(np.zeros((4, 3)))


def _mirror_scene(scene, about_y: float):
    def my(y):
        return 2 * about_y - y
    x, y, yaw = scene.robot_start
    objects = [dataclasses.replace(o, xy=(o.xy[0], my(o.xy[1])), yaw=-o.yaw, velocity=(o.velocity[0], -o.velocity[1]))
               for o in scene.objects]
    return dataclasses.replace(scene, robot_start=(x, my(y), -yaw), objects=objects)


@pytest.mark.parametrize("family", ["go_avoid", "go_through"])
def test_a_flipped_frame_is_the_view_of_the_mirrored_scene(family):
    """The premise of data/mirror.py, in the simulator: the head camera's view of a scene mirrored
    about a line, flipped, is the view of the scene.  The line runs along the middle of a row of
    the floor's 1 m checks (a checkerboard mirrored about a grid line swaps its colours); the
    sun's slant is not mirrored, so object faces may be lit differently, but every pixel shows
    the same body (a tunnel's walls swap their geom numbers) and the floor and sky pixels are
    the same colour."""
    from quard_sim.tasks.scenes import episode_scene
    from quard_sim.world import World

    def view(scene):   # -> the body each pixel shows (0: the floor, -1: the sky), RGB
        with World(add_objects=scene.add_to_spec, image_size=(64, 64)) as w:
            x, y, _ = scene.robot_start
            tx, ty = scene.target.xy
            w.reset((x, y, math.atan2(ty - y, tx - x)))      # facing the target: objects in view
            seg = w.head_segmentation()
            return np.where(seg >= 0, w.model.geom_bodyid[seg], -1), w.render("head").astype(int)

    scene = episode_scene(family, 3)
    body, rgb = view(scene)
    mbody, mrgb = view(_mirror_scene(scene, about_y=0.5))
    objects = mbody > 0
    assert objects.mean() > 0.02                                        # objects are in view
    flipped = mirror_frames(body[..., None])[..., 0]
    assert (flipped == mbody).mean() > 0.995
    diff = np.abs(mirror_frames(rgb) - mrgb).max(axis=-1)
    assert (diff[~objects] <= 3).mean() > 0.99
    _, wrong = view(_mirror_scene(scene, about_y=0.0))                  # about a grid line: the checks
    assert (np.abs(mirror_frames(rgb) - wrong).max(axis=-1)[~objects] <= 3).mean() < 0.8   # swap colours


@pytest.fixture()
def folder(tmp_path):
    # A DAgger-labelled go_to episode: its labels have vy = 0.2, so the mirror has something to negate.
    write_episode(tmp_path, "go", source="auto", final=eb.TIMEOUT, seed=1, expert=True)
    write_episode(tmp_path, "box", source="demo", family="distinguish", seed=2,
                  instruction="Distinguish letter B normally with a bounding gait.")
    return tmp_path


def test_dataset_adds_mirrored_samples_of_the_named_families_only(folder):
    plain = EpisodeDataset(folder, progress=False)
    ds = EpisodeDataset(folder, progress=False, mirror_families=MIRROR_FAMILIES)
    assert len(plain) == 20 and len(ds) == 30                         # go_to's 10 steps again
    assert [ds.is_mirrored(i) for i in range(len(ds))] == [False] * 20 + [True] * 10
    assert ds.family_per_sample()[20:].tolist() == ["go_to"] * 10     # distinguish is not mirrored
    assert ds.is_demo_mask().tolist() == plain.is_demo_mask().tolist() + [True] * 10
    recorded = {(plain[i]["episode"], plain[i]["step"]): plain[i] for i in range(len(plain))}
    for i in range(20, 30):
        s = ds[i]
        r = recorded[(s["episode"], s["step"])]
        assert s["mirrored"] and not r["mirrored"]
        assert np.array_equal(s["images"].numpy(), mirror_frames(r["images"].numpy()))
        assert s["actions"][VY] == action_tokenizer.NUM_BINS - 1 - r["actions"][VY] != r["actions"][VY]
        keep = [d for d in range(cs.DIM) if d not in (VY, WZ)]
        assert s["actions"][keep].tolist() == r["actions"][keep].tolist()
        assert (s["reward"], s["done"], s["keyframe"], s["instruction"]) == (
            r["reward"], r["done"], r["keyframe"], r["instruction"])
    assert np.array_equal(ds.episode_frames(0, mirrored=True), mirror_frames(ds.episode_frames(0)))
    with pytest.raises(ValueError, match="mirror_families: unknown task families"):
        EpisodeDataset(folder, progress=False, mirror_families=("go_left",))


def test_mirrored_samples_swap_the_grounding_labels(tmp_path):
    from quard_sim.tasks.scenes import episode_scene
    scene = episode_scene("go_to", 11)
    write_episode(tmp_path, "turning", family="go_to", seed=11, instruction=scene.instruction,
                  seconds=6.0, spin=2 * math.pi / 300)
    ds = EpisodeDataset(tmp_path, progress=False, target_places=True, history=3, mirror_families=("go_to",))
    n = len(ds) // 2
    places = [ds[i]["target_place"].tolist() for i in range(n)]
    mirrored = [ds[n + i]["target_place"].tolist() for i in range(n)]
    assert {1, 3} <= {p for ps in places for p in ps}                 # the turn shows it left and right
    assert mirrored == [mirror_places(p).tolist() for p in places]


def test_mirror_in_view_only_serves_the_out_of_view_steps_as_recorded(tmp_path):
    """The search turns (target out of view) stay one-sided: those mirrored draws come back unmirrored."""
    from quard_sim.tasks.scenes import episode_scene
    scene = episode_scene("go_to", 11)
    write_episode(tmp_path, "turning", family="go_to", seed=11, instruction=scene.instruction,
                  seconds=6.0, spin=2 * math.pi / 300)
    ds = EpisodeDataset(tmp_path, progress=False, target_places=True, history=3, mirror_families=("go_to",),
                        mirror_in_view_only=True)
    n = len(ds) // 2
    served = [ds[n + i] for i in range(n)]
    now = [s["target_place"][-1].item() for s in served]           # the current frame's place
    assert [s["mirrored"] for s in served] == [p in (1, 2, 3) for p in now] and 0 in now and 2 in now
    for i, s in enumerate(served):
        if not s["mirrored"]:
            assert s["images"].equal(ds[i]["images"]) and s["actions"].equal(ds[i]["actions"])
    with pytest.raises(ValueError, match="needs target_places"):
        EpisodeDataset(tmp_path, progress=False, mirror_families=("go_to",), mirror_in_view_only=True)
