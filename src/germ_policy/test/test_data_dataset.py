"""EpisodeDataset: the training-sample contract, index cache, bad bags, demo mixing."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from germ_policy import action_tokenizer
from germ_policy.data import episode_bag as eb
from germ_policy.data.dataset import (
    INDEX_FILE, EpisodeDataset, collate, index_bags, keyframes, mc_returns, mix_sampler, split_root,
    step_frame_windows)

from episode_fixtures import episode_stream, write_episode

# write_episode: 2 s episodes, frames at 10 Hz carry their index in red, 10 steps.


@pytest.fixture()
def folder(tmp_path):
    write_episode(tmp_path, "demo_a", source="demo", seed=1)
    write_episode(tmp_path, "auto_b", source="auto", final=eb.FAILURE, family="stop", seed=2)
    return tmp_path


def test_sample_follows_the_contract(folder):
    ds = EpisodeDataset(folder, progress=False, gamma=0.9)
    assert len(ds) == 20 and ds.skipped == []
    by_key = {(ds[i]["episode"], ds[i]["step"]): ds[i] for i in range(len(ds))}
    s = by_key[("demo_a", 3)]
    assert s["images"].shape == (7, 32, 32, 3) and s["images"].dtype == torch.uint8
    # Steps are 5 Hz, frames 10 Hz: step k's frame is frame 2k (red channel = frame index).
    assert s["images"][:, 0, 0, 0].tolist() == [0, 0, 0, 2, 4, 6, 8]  # steps 0,0,0,1,2,3 then 4
    assert s["instruction"].startswith("Go to the red cube")
    assert s["actions"].dtype == torch.int64 and s["actions"].shape == (12,)
    with eb.EpisodeBagReader(folder / "demo_a") as r:
        cmds = r.read_steps().commands
    assert s["actions"].tolist() == action_tokenizer.encode(cmds[3]).tolist()
    assert s["reward"].item() == 0.0 and s["done"].item() == 0.0 and s["is_demo"] is True
    assert s["mc_return"].item() == pytest.approx(0.9 ** 6)

    last = by_key[("demo_a", 9)]
    assert last["reward"].item() == 1.0 and last["done"].item() == 1.0 and last["mc_return"].item() == 1.0
    assert last["images"][:, 0, 0, 0].tolist() == [8, 10, 12, 14, 16, 18, 18]  # next frame repeats at the end
    assert last["actions"][-1].item() == action_tokenizer.NUM_BINS - 1  # terminate
    fail = by_key[("auto_b", 9)]
    assert fail["reward"].item() == 0.0 and fail["done"].item() == 1.0 and fail["mc_return"].item() == 0.0
    assert fail["is_demo"] is False
    assert not any(ds[i]["keyframe"] for i in range(len(ds)))   # one command all along: no keyframe


def test_keyframes_are_where_a_turn_on_the_spot_starts_or_ends():
    from low_level_ctrl import command_space as cs
    cmds = np.zeros((8, cs.DIM))
    i = cs.INDEX
    cmds[1:3, i["wz"]] = 0.8                     # steps 1-2 turn on the spot
    cmds[3, [i["vx"], i["wz"]]] = 0.5, 0.8       # step 3 turns while walking: not on the spot
    cmds[5:7, i["wz"]] = -0.8                    # steps 5-6 turn again (the other way)...
    cmds[7, i["terminate"]] = 1.0                # ...and step 7 ends the episode: not a keyframe
    assert keyframes(cmds).tolist() == [False, True, False, True, False, True, False, False]


def test_sidestep_keyframes_add_where_the_sidestep_side_changes():
    from low_level_ctrl import command_space as cs
    cmds = np.zeros((9, cs.DIM))
    i = cs.INDEX
    cmds[2:4, i["vy"]] = 0.4                     # steps 2-3 step left...
    cmds[4:6, i["vy"]] = -0.4                    # ...4-5 right (a change of side)
    cmds[6, i["vy"]] = 0.05                      # step 6 drifts below the walking threshold: no sidestep
    cmds[7, i["wz"]] = 0.8                       # step 7 turns on the spot
    cmds[8, [i["vy"], i["terminate"]]] = 0.4, 1.0  # the terminate step is never a keyframe
    assert keyframes(cmds).tolist() == [False] * 7 + [True, False]      # the turns only, as before
    assert keyframes(cmds, sidesteps=True).tolist() == [False, False, True, False, True, False, True, True, False]


def test_images_next_is_the_state_at_t_plus_1(folder):
    ds = EpisodeDataset(folder, progress=False)
    for i in range(len(ds) - 1):
        a, b = ds[i], ds[i + 1]
        if a["episode"] == b["episode"]:
            assert torch.equal(a["images"][1:], b["images"][:-1])


def test_a_strided_history_spaces_its_frames_and_spans_its_transition(folder):
    """history_stride=3: state frames 3 ticks apart; the next state is 3 ticks later (the window
    shifted by one frame); the transition that reaches the end gets the discounted reward."""
    ds = EpisodeDataset(folder, progress=False, gamma=0.9, history=3, history_stride=3)
    by_key = {(ds[i]["episode"], ds[i]["step"]): ds[i] for i in range(len(ds))}
    s = by_key[("demo_a", 5)]
    assert s["images"][:, 0, 0, 0].tolist() == [0, 4, 10, 16]          # steps 0 (clamped), 2, 5; then 8
    assert torch.equal(s["images"][1:], by_key[("demo_a", 8)]["images"][:-1])
    for t in range(10):
        r, d = by_key[("demo_a", t)]["reward"].item(), by_key[("demo_a", t)]["done"].item()
        if t < 7:   # steps 7, 8, 9 end within their 3-tick transition
            assert (r, d) == (0.0, 0.0), t
        else:
            assert d == 1.0 and r == pytest.approx(0.9 ** (9 - t)), t
    assert [by_key[("auto_b", t)]["reward"].item() for t in (7, 8, 9)] == [0.0, 0.0, 0.0]  # failure: 0
    with pytest.raises(ValueError, match="history_stride"):
        EpisodeDataset(folder, progress=False, history_stride=0)


def test_an_uneven_history_returns_the_next_state_as_its_own_window(folder):
    """history_ticks (6, 2, 1, 0): frames t-6, t-2, t-1, t, then the same ticks from t+1 (the
    window shifted by one frame would not be a state); the transition spans one tick."""
    ds = EpisodeDataset(folder, progress=False, gamma=0.9, history=4, history_ticks=[6, 2, 1, 0])
    by_key = {(ds[i]["episode"], ds[i]["step"]): ds[i] for i in range(len(ds))}
    s = by_key[("demo_a", 7)]
    assert s["images"].shape[0] == 8
    assert s["images"][:, 0, 0, 0].tolist() == [2, 10, 12, 14, 4, 12, 14, 16]   # steps 1, 5, 6, 7; 2, 6, 7, 8
    assert torch.equal(s["images"][4:], by_key[("demo_a", 8)]["images"][:4])
    assert by_key[("demo_a", 0)]["images"][:, 0, 0, 0].tolist() == [0, 0, 0, 0, 0, 0, 0, 2]  # clamped at 0
    for t in range(10):
        r, d = by_key[("demo_a", t)]["reward"].item(), by_key[("demo_a", t)]["done"].item()
        assert (r, d) == ((0.9 ** (9 - t), 1.0) if t == 9 else (0.0, 0.0)), t
    for bad in ([2, 1], [3, 2, 2, 0], [4, 2, 1, 1]):
        with pytest.raises(ValueError, match="history_ticks"):
            EpisodeDataset(folder, progress=False, history=len(bad), history_ticks=bad)
    with pytest.raises(ValueError, match="stride"):
        EpisodeDataset(folder, progress=False, history=4, history_ticks=[6, 2, 1, 0], history_stride=2)


def test_helpers():
    assert mc_returns(3, 1.0, 0.5).tolist() == [0.25, 0.5, 1.0]
    assert mc_returns(2, 0.0, 0.5).tolist() == [0.0, 0.0]
    w = step_frame_windows(4, 3)
    assert w.tolist() == [[0, 0, 0, 1], [0, 0, 1, 2], [0, 1, 2, 3], [1, 2, 3, 3]]
    assert step_frame_windows(6, 3, 2).tolist() == [[0, 0, 0, 2], [0, 0, 1, 3], [0, 0, 2, 4],
                                                    [0, 1, 3, 5], [0, 2, 4, 5], [1, 3, 5, 5]]


def test_collate_stacks_tensors_and_lists_strings(folder):
    ds = EpisodeDataset(folder, progress=False, history=2)
    batch = collate([ds[0], ds[15]])
    assert batch["images"].shape == (2, 3, 32, 32, 3)
    assert batch["actions"].shape == (2, 12) and batch["reward"].dtype == torch.float32
    assert batch["is_demo"].dtype == torch.bool and batch["step"].tolist() == [ds[0]["step"], ds[15]["step"]]
    assert isinstance(batch["instruction"], list) and len(batch["episode"]) == 2
    loader = torch.utils.data.DataLoader(ds, batch_size=4, collate_fn=collate)
    assert sum(len(b["episode"]) for b in loader) == len(ds)


def test_resize_and_filters(folder):
    ds = EpisodeDataset(folder, progress=False, image_size=16, sources=("demo",))
    assert len(ds) == 10 and ds[0]["images"].shape == (7, 16, 16, 3)
    assert len(EpisodeDataset(folder, progress=False, families=("stop",))) == 10
    with pytest.raises(ValueError, match="no usable episode bags"):
        EpisodeDataset(folder, progress=False, families=("go_through",))
    with pytest.raises(ValueError, match="gamma"):
        EpisodeDataset(folder, progress=False, gamma=1.5)
    with pytest.raises(FileNotFoundError):
        EpisodeDataset(folder / "nope", progress=False)


def test_index_is_cached_and_rebuilt_when_a_bag_changes(folder, monkeypatch):
    index_bags(folder, progress=False)
    cache = json.loads((folder / INDEX_FILE).read_text())
    assert set(cache["bags"]) == {"demo_a", "auto_b"}
    calls = []
    import germ_policy.data.dataset as dataset_mod
    real = dataset_mod.inspect_bag
    monkeypatch.setattr(dataset_mod, "inspect_bag", lambda p: calls.append(p.name) or real(p))
    assert [e.ok for e in index_bags(folder, progress=False)] == [True, True]
    assert calls == []  # nothing changed: all from the cache
    write_episode(folder, "demo_c", seed=3)
    mcap = folder / "auto_b" / "auto_b.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])  # damaged after it was indexed
    entries = {e.name: e for e in index_bags(folder, progress=False)}
    assert sorted(calls) == ["auto_b", "demo_c"]
    assert entries["demo_c"].ok and not entries["auto_b"].ok and "truncated" in entries["auto_b"].error


def test_unreadable_cache_is_rebuilt(folder):
    index_bags(folder, progress=False)
    (folder / INDEX_FILE).write_text('{"version": 1, "bags": {"demo_a": ')  # half-written
    assert [e.ok for e in index_bags(folder, progress=False)] == [True, True]
    json.loads((folder / INDEX_FILE).read_text())  # valid again


def test_truncated_bag_is_reported_and_skipped(folder):
    mcap = folder / "demo_a" / "demo_a.mcap"
    mcap.write_bytes(mcap.read_bytes()[:3000])
    ds = EpisodeDataset(folder, progress=False)
    assert len(ds) == 10 and {ds[i]["episode"] for i in range(len(ds))} == {"auto_b"}
    assert [name for name, _ in ds.skipped] == ["demo_a"] and "truncated" in ds.skipped[0][1]


def test_bag_damaged_during_training_does_not_stop_it(folder):
    ds = EpisodeDataset(folder, progress=False, cache_episodes=1)
    mcap = folder / "demo_a" / "demo_a.mcap"
    mcap.write_bytes(mcap.read_bytes()[:3000])
    os.utime(mcap)
    samples = [ds[i] for i in range(len(ds))]
    assert {s["episode"] for s in samples} == {"auto_b"}
    assert any(name == "demo_a" for name, _ in ds.skipped)


def test_mix_sampler_draws_demos_at_the_given_ratio(tmp_path):
    for i in range(3):
        write_episode(tmp_path, f"demo_{i}", source="demo", seed=i, family="stop" if i == 0 else "go_to")
    write_episode(tmp_path, "auto_0", source="auto", seed=9)
    ds = EpisodeDataset(tmp_path, progress=False)
    assert ds.is_demo_mask().mean() == 0.75
    families = ds.family_per_sample()
    assert len(families) == len(ds) and set(families) == {"stop", "go_to"}
    assert all(families[i] == ds.episodes[ds.locate(i)[0]].meta["family"] for i in range(len(ds)))
    draws = list(mix_sampler(ds, demo_ratio=0.25, num_samples=4000, seed=0))
    demo_share = ds.is_demo_mask()[draws].mean()
    assert abs(demo_share - 0.25) < 0.03
    assert list(mix_sampler(ds, 0.25, 50, seed=1)) == list(mix_sampler(ds, 0.25, 50, seed=1))
    with pytest.raises(ValueError, match="demo_ratio"):
        mix_sampler(ds, demo_ratio=1.2)


def test_expert_labels_replace_the_executed_commands_as_a_demo(tmp_path):
    """A DAgger bag (policy drove, timed out) trains on its /expert_command labels, as a demo of reward 1;
    with expert_labels=False it is the auto episode it was."""
    write_episode(tmp_path, "dagger", source="auto", final=eb.TIMEOUT, seed=3, expert=True)
    with eb.EpisodeBagReader(tmp_path / "dagger") as r:
        steps = r.read_steps()
    assert steps.expert_commands.shape == steps.commands.shape
    assert (steps.expert_commands[:, 1] == 0.2).all() and (steps.commands[:, 1] == 0.0).all()

    ds = EpisodeDataset(tmp_path, progress=False, gamma=0.9)
    assert ds.is_demo_mask().all()
    by_step = {ds[i]["step"]: ds[i] for i in range(len(ds))}
    assert by_step[4]["actions"].tolist() == action_tokenizer.encode(steps.expert_commands[4]).tolist()
    assert by_step[4]["is_demo"] is True and by_step[4]["mc_return"].item() == pytest.approx(0.9 ** 5)
    assert by_step[9]["reward"].item() == 1.0

    executed = EpisodeDataset(tmp_path, progress=False, expert_labels=False)
    s = {executed[i]["step"]: executed[i] for i in range(len(executed))}
    assert s[4]["actions"].tolist() == action_tokenizer.encode(steps.commands[4]).tolist()
    assert s[4]["is_demo"] is False and s[9]["reward"].item() == 0.0 and not executed.is_demo_mask().any()


def test_dagger_in_view_only_weighs_out_the_labels_of_the_search(tmp_path):
    """dagger_in_view_only: a DAgger bag's steps weigh 0 where the current frame does not show the
    target (the labeller searches there), 1 where it does; a demonstration's steps all weigh 1."""
    import math
    from quard_sim.tasks.scenes import episode_scene
    scene = episode_scene("go_to", 11)
    for name, expert in (("dagger", True), ("demo", False)):   # the same turn on the spot
        write_episode(tmp_path / name, name, source="auto" if expert else "demo", family="go_to", seed=11,
                      instruction=scene.instruction, seconds=6.0, spin=2 * math.pi / 300, expert=expert)
    ds = EpisodeDataset(tmp_path, progress=False, target_places=True, history=3, dagger_in_view_only=True)
    served = [ds[i] for i in range(len(ds))]
    dagger = [s for s in served if s["episode"] == "dagger"]
    demo = [s for s in served if s["episode"] == "demo"]
    in_view = [s["target_place"][-1].item() > 0 for s in dagger]
    assert any(in_view) and not all(in_view)
    assert [s["weight"].item() for s in dagger] == [float(v) for v in in_view]
    assert all(s["weight"].item() == 1.0 for s in demo) and len(demo) == len(dagger)
    plain = EpisodeDataset(tmp_path, progress=False, target_places=True, history=3)
    assert all(plain[i]["weight"].item() == 1.0 for i in range(len(plain)))
    with pytest.raises(ValueError, match="needs target_places"):
        EpisodeDataset(tmp_path, progress=False, dagger_in_view_only=True)


def test_expert_labels_missing_for_some_commands_is_a_bad_bag(tmp_path):
    meta = eb.EpisodeMeta("half_labelled", family="go_to", instruction="Go to the red cube.", source="auto")
    with eb.EpisodeBagWriter(tmp_path, meta) as w:
        labels = 0
        for topic, stamp, msg in episode_stream(meta, expert=True):
            if topic == eb.EXPERT_TOPIC:
                labels += 1
                if labels == 3:
                    continue  # one tick without its label
            w.write(topic, stamp, msg)
        w.close(outcome="success", reward=1.0)
    write_episode(tmp_path, "fine", seed=1)
    ds = EpisodeDataset(tmp_path, progress=False)
    assert len(ds) == 10 and [name for name, _ in ds.skipped] == ["half_labelled"]
    assert "9 /expert_command labels for 10 commands" in ds.skipped[0][1]


def test_a_root_can_name_the_families_to_take_from_it(folder, tmp_path_factory):
    other = tmp_path_factory.mktemp("other")
    write_episode(other, "demo_c", source="demo", family="go_through", seed=3)
    ds = EpisodeDataset([f"{folder}@stop", other], progress=False)
    assert sorted(e.name for e in ds.episodes) == ["auto_b", "demo_c"]        # go_to of folder left out
    assert len(EpisodeDataset([f"{folder}@go_to, stop"], progress=False)) == 20
    with pytest.raises(ValueError, match="unknown task families"):
        EpisodeDataset([f"{folder}@go_anywhere"], progress=False)
    assert split_root(folder) == (folder, None)
    odd = tmp_path_factory.mktemp("a@b")                                      # a real name with an @
    assert split_root(odd) == (odd, None)


def test_ego_motion_samples_carry_the_odometry_pose_of_every_window_frame(tmp_path):
    write_episode(tmp_path, "walk", seed=1)                                   # along x at 0.5 m/s
    write_episode(tmp_path, "spin", seed=2, spin=0.02)                        # on the spot, 1 rad/s
    ds = EpisodeDataset(tmp_path, progress=False, ego_motion=True, mirror_families=("go_to",))
    by_key = {(ds[i]["episode"], ds[i]["step"], ds[i]["mirrored"]): ds[i] for i in range(len(ds))}
    walk = by_key[("walk", 3, False)]["poses"]
    assert walk.dtype == torch.float32 and walk.shape == (7, 3)
    # The window's steps are 0, 0, 0, 1, 2, 3 and then 4 (the next state); a step's frame is at tick 10 k.
    np.testing.assert_allclose(walk[:, 0], [0, 0, 0, 0.1, 0.2, 0.3, 0.4], atol=1e-6)
    np.testing.assert_allclose(walk[:, 1:], 0, atol=1e-6)
    spin = by_key[("spin", 3, False)]["poses"]
    np.testing.assert_allclose(spin[:, 2], [0, 0, 0, 0.2, 0.4, 0.6, 0.8], atol=1e-5)
    mirrored = by_key[("spin", 3, True)]["poses"]
    np.testing.assert_allclose(mirrored.numpy(), spin.numpy() * [1, -1, -1], atol=1e-6)
    assert "poses" not in EpisodeDataset(tmp_path, progress=False)[0]        # only when asked for
