"""germ collect: shards, reproducibility, labels, resume, and a worker killed mid-episode."""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from germ_policy.collect import CollectConfig, collect, main, plan
from germ_policy.data import episode_bag as eb
from germ_policy.data.dataset import EpisodeDataset, index_bags

SHORT = dict(image_size=48, max_seconds=1.0, workers=1)  # ~1 s of sim per episode keeps tests quick


def test_shards_partition_the_collection():
    cfg = CollectConfig(episodes=11, seed=100, families=("go_to", "stop"))
    full = plan(cfg)
    assert [j.seed for j in full] == list(range(100, 111))
    assert [j.family for j in full[:3]] == ["go_to", "stop", "go_to"]
    parts = [plan(CollectConfig(episodes=11, seed=100, families=("go_to", "stop"), shard=(i, 3))) for i in range(3)]
    assert sorted(j.index for p in parts for j in p) == list(range(11))
    assert len({j.episode_id for j in full}) == 11  # unique bag names


def test_dropped_families_leave_the_other_episodes_as_planned():
    cfg = CollectConfig(episodes=12, seed=100, families=("go_to", "go_avoid", "stop"), gaits=("trotting", "bounding"))
    kept = plan(replace(cfg, drop_families=("go_avoid",)))
    assert kept == [j for j in plan(cfg) if j.family != "go_avoid"] and len(kept) == 8
    with pytest.raises(ValueError, match="leaves none"):
        replace(cfg, families=("go_avoid",), drop_families=("go_avoid",)).check()
    with pytest.raises(ValueError, match="unknown task families to drop"):
        replace(cfg, drop_families=("go_avoidd",)).check()


def test_same_seed_gives_the_same_episode(tmp_path):
    runs = []
    for name in ("a", "b"):
        cfg = CollectConfig(families=("go_avoid",), episodes=1, seed=7, driver="perturbed", out=tmp_path / name, **SHORT)
        (res,) = collect(cfg, progress=False)
        with eb.EpisodeBagReader(cfg.out / res["episode_id"]) as r:
            runs.append((r.meta, r.read_steps()))
    (ma, sa), (mb, sb) = runs
    assert ma == mb and ma.driver == "perturbed" and ma.source == "auto" and ma.seed == 7
    assert np.array_equal(sa.commands, sb.commands) and np.array_equal(sa.frames, sb.frames)
    assert sa.frames.shape[1:] == (48, 48, 3)
    assert len(sa.commands) == 6  # 5 Hz for 1 s, plus the final tick


def test_bag_content_and_labels(tmp_path):
    cfg = CollectConfig(families=("go_to",), episodes=1, seed=3, driver="expert", out=tmp_path, **SHORT)
    (res,) = collect(cfg, progress=False)
    assert res["status"] == "timeout" and res["success"] is False
    with eb.EpisodeBagReader(tmp_path / res["episode_id"]) as r:
        # The expert did not succeed (cut at 1 s): stored as sub-optimal, not as a demo.
        assert (r.meta.source, r.meta.outcome, r.meta.reward, r.meta.driver) == ("auto", "timeout", 0.0, "expert")
        assert r.meta.instruction and r.meta.family == "go_to"
        counts = r.message_counts
        assert counts["/camera/image_raw"] == 11 and counts["/high_level_command"] == 6
        assert 49 <= counts["/odom"] == counts["/joint_states"] == counts["/joint_targets"] <= 52  # 50 Hz
        assert counts["/instruction"] == 1 and counts["/episode/status"] >= 2
        statuses = [m for _, _, m in r.messages([eb.STATUS_TOPIC])]
        stamps = [t for _, t, _ in r.messages(["/odom"])]
    assert statuses[0].state == eb.RUNNING and statuses[-1].state == eb.TIMEOUT
    assert statuses[-1].source == "auto" and statuses[-1].reward == 0.0
    assert np.allclose(np.diff(stamps), 0.02e9, atol=1e6)


def test_rerun_resumes_and_skips_finished_bags(tmp_path):
    cfg = CollectConfig(families=("stop",), episodes=2, seed=0, out=tmp_path, **SHORT)
    first = collect(cfg, progress=False)
    assert [r["skipped"] for r in first] == [False, False]
    mtimes = {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir() if not p.name.startswith(".")}
    again = collect(CollectConfig(**{**cfg.__dict__, "episodes": 3}), progress=False)
    assert sorted(r["skipped"] for r in again) == [False, True, True]
    for name, mtime in mtimes.items():
        assert (tmp_path / name).stat().st_mtime_ns == mtime  # untouched
    assert len(EpisodeDataset(tmp_path, progress=False).episodes) == 3


def test_obstacle_height_reaches_the_collected_scene(tmp_path):
    """--obstacle-height: the same seed's episode (seed 2 starts facing the obstacle), the obstacle lower in
    its first frame; bad heights refused."""
    from germ_policy.collect import parse_args
    from quard_sim.tasks.scenes import SceneConfig
    assert CollectConfig().obstacle_height == SceneConfig().obstacle_height   # collect keeps the task's default
    assert parse_args(["--obstacle-height", "0.2"]).obstacle_height == 0.2
    frames = {}
    for h in (0.35, 0.2):
        cfg = CollectConfig(families=("go_avoid",), episodes=1, seed=2, obstacle_height=h, out=tmp_path / str(h), **SHORT)
        (res,) = collect(cfg, progress=False)
        with eb.EpisodeBagReader(cfg.out / res["episode_id"]) as r:
            frames[h] = r.read_steps().frames
    assert frames[0.35].shape == frames[0.2].shape
    assert np.abs(frames[0.35][0].astype(int) - frames[0.2][0].astype(int)).max() > 50
    for bad in (float("nan"), 0.0, 2.0):
        with pytest.raises(ValueError, match="obstacle_height"):
            replace(cfg, obstacle_height=bad).check()


def test_bad_options_are_clear_errors(tmp_path, capsys):
    assert main(["--family", "dance", "--out", str(tmp_path)]) == 2
    assert "unknown task families" in capsys.readouterr().err
    assert main(["--driver", "policy", "--out", str(tmp_path)]) == 2
    assert "--policy CKPT" in capsys.readouterr().err
    assert main(["--driver", "dagger", "--out", str(tmp_path)]) == 2
    assert "--driver dagger needs --policy CKPT" in capsys.readouterr().err
    assert main(["--policy", str(tmp_path), "--beta", "1.5", "--out", str(tmp_path)]) == 2
    assert "beta must be in [0, 1]" in capsys.readouterr().err
    assert main(["--policy", str(tmp_path / "missing"), "--out", str(tmp_path)]) == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--shard", "2of4"])
    assert main(["--shard", "4/4", "--out", str(tmp_path)]) == 2


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


def test_sigkill_of_a_worker_leaves_no_finished_looking_episode(tmp_path):
    out = tmp_path / "bags"
    log = tmp_path / "collect.log"  # a file, not a pipe: a full pipe would block the collector
    proc = subprocess.Popen(
        [sys.executable, "-m", "germ_policy.collect", "--families", "go_avoid", "--episodes", "2", "--workers", "2",
         "--image-size", "48", "--out", str(out)],
        stdout=log.open("w"), stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        end = time.monotonic() + 90
        partial = out / eb.PARTIAL_DIR
        # Wait until a worker is writing an episode (its mcap has data).
        while time.monotonic() < end and not any(f.stat().st_size > 0 for f in partial.glob("*/*.mcap")):
            assert proc.poll() is None, log.read_text()
            time.sleep(0.1)
        workers = [c for c in _children(proc.pid)
                   if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text(errors="replace")]
        assert workers, "no worker process found"
        os.kill(workers[0], signal.SIGKILL)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 1, log.read_text()
    assert "a worker process died" in log.read_text()
    # Whatever finished is sound; the killed episode is only a .partial, reported as unfinished.
    finished = eb.list_episode_bags(out)
    for bag in finished:
        eb.EpisodeBagReader(bag).close()
    entries = index_bags(out, progress=False)
    assert any(not e.ok and "unfinished" in e.error for e in entries)
    assert all(e.ok for e in entries if ".partial" not in e.path)


@pytest.mark.parametrize("ego_motion", [False, True])
def test_policy_driver_labels_episodes_auto_with_its_checkpoint(tmp_path, ego_motion):
    """--policy CKPT: a (random, tiny) GeRM checkpoint drives; its commands are decoded action tokens.
    A checkpoint that reads its own motion gets the robot's poses."""
    import torch

    from germ_policy import action_tokenizer
    from germ_policy.policies.germ.configuration_germ import GermConfig
    from germ_policy.policies.germ.modeling_germ import GermModel, save_pretrained

    torch.manual_seed(0)
    ckpt = save_pretrained(GermModel(GermConfig.from_preset("tiny", pretrained_backbone=False, ego_motion=ego_motion)),
                           tmp_path / "ckpt")
    cfg = CollectConfig(families=("distinguish",), episodes=1, seed=2, driver="policy", policy=str(ckpt),
                        out=tmp_path / "bags", image_size=64, max_seconds=0.6, workers=1)
    (res,) = collect(cfg, progress=False)
    assert "error" not in res, res
    with eb.EpisodeBagReader(cfg.out / res["episode_id"]) as r:
        assert (r.meta.driver, r.meta.source, r.meta.policy_checkpoint) == ("policy", "auto", str(ckpt))
        statuses = [m for _, _, m in r.messages([eb.STATUS_TOPIC])]
        cmds = r.read_steps().commands
    assert statuses[-1].policy_checkpoint == str(ckpt)
    assert np.allclose(action_tokenizer.decode(action_tokenizer.encode(cmds)), cmds, atol=1e-5)


def test_dagger_driver_executes_the_mixture_and_records_the_experts_labels(tmp_path):
    """--driver dagger: beta = 1 is the expert's episode (labels = executed = expert bag); beta = 0 executes
    the policy's decoded tokens while every tick still gets the expert's label, which training then learns."""
    import torch

    from _germ_testing import never_terminates
    from germ_policy import action_tokenizer
    from germ_policy.policies.germ.configuration_germ import GermConfig
    from germ_policy.policies.germ.modeling_germ import GermModel, save_pretrained

    torch.manual_seed(0)
    model = never_terminates(GermModel(GermConfig.from_preset("tiny", pretrained_backbone=False)))
    ckpt = save_pretrained(model, tmp_path / "ckpt")
    common = dict(families=("go_to",), episodes=1, seed=4, image_size=64, max_seconds=1.2, workers=1)

    def steps_of(out, **kw):
        (res,) = collect(CollectConfig(out=tmp_path / out, **common, **kw), progress=False)
        assert "error" not in res, res
        with eb.EpisodeBagReader(tmp_path / out / res["episode_id"]) as r:
            return r.meta, r.read_steps()

    _, expert = steps_of("expert", driver="expert")
    meta, mixed = steps_of("beta1", driver="dagger", policy=str(ckpt), beta=1.0)
    assert (meta.driver, meta.source) == ("dagger", "auto")
    assert np.allclose(mixed.commands, expert.commands) and np.allclose(mixed.expert_commands, expert.commands)

    _, dag = steps_of("beta0", driver="dagger", policy=str(ckpt), beta=0.0)
    assert expert.expert_commands is None and dag.expert_commands.shape == dag.commands.shape
    assert np.allclose(dag.expert_commands[0], expert.commands[0])  # same first state, same label
    assert np.allclose(action_tokenizer.decode(action_tokenizer.encode(dag.commands)), dag.commands, atol=1e-5)
    assert not np.allclose(dag.commands, dag.expert_commands)
    ds = EpisodeDataset(tmp_path / "beta0", progress=False)
    assert ds.is_demo_mask().all()
    assert ds[0]["actions"].tolist() == action_tokenizer.encode(dag.expert_commands[0]).tolist()


def test_dart_driver_executes_a_drifted_expert_and_records_its_clean_labels(tmp_path):
    """--driver dart: the executed commands drift away from the expert's labels (velocities only,
    reproducibly per seed); every tick keeps the expert's clean command, and training learns those."""
    from germ_policy import action_tokenizer

    common = dict(families=("go_avoid",), episodes=1, seed=5, image_size=48, max_seconds=2.0, workers=1)

    def steps_of(out, **kw):
        (res,) = collect(CollectConfig(out=tmp_path / out, driver="dart", **common, **kw), progress=False)
        assert "error" not in res, res
        with eb.EpisodeBagReader(tmp_path / out / res["episode_id"]) as r:
            return r.meta, r.read_steps()

    meta, a = steps_of("a")
    _, b = steps_of("b")
    assert meta.driver == "dart" and a.expert_commands.shape == a.commands.shape
    assert np.array_equal(a.commands, b.commands) and np.array_equal(a.expert_commands, b.expert_commands)
    moving = np.abs(a.expert_commands[:, :3]).max(axis=1) > 0.05
    assert moving.sum() >= 5
    executed_vs_label = a.commands[:, :3] - a.expert_commands[:, :3]
    assert np.abs(executed_vs_label[moving]).max() > 0.05          # the drift is executed ...
    assert np.allclose(a.commands[:, 3:11], a.expert_commands[:, 3:11])  # ... on velocities only

    # the heading left alone (--dart-fields vx,vy): wz is the expert's, vx / vy drift as with all three
    _, path = steps_of("path", dart=replace(CollectConfig().dart, noise=CollectConfig().dart.noise[:2] + (0.0,),
                                              max_delay_ticks=0))
    assert np.allclose(path.commands[:, 2], path.expert_commands[:, 2])
    assert np.abs(path.commands[:, :2] - path.expert_commands[:, :2]).max() > 0.05

    _, still = steps_of("clean", dart=replace(CollectConfig().dart, noise=(0.0, 0.0, 0.0), max_delay_ticks=0))
    assert np.allclose(still.commands, still.expert_commands)     # no disturbance: the expert itself
    ds = EpisodeDataset(tmp_path / "a", progress=False)
    assert ds.is_demo_mask().all()
    assert ds[0]["actions"].tolist() == action_tokenizer.encode(a.expert_commands[0]).tolist()


def test_dart_options_scale_the_drift_and_set_the_delay():
    from germ_policy.collect import parse_args

    cfg = parse_args(["--driver", "dart", "--dart-scale", "0.5", "--dart-delay", "0"])
    assert np.allclose(cfg.dart.noise, np.array(CollectConfig().dart.noise) * 0.5)
    assert cfg.dart.max_delay_ticks == 0
    assert parse_args(["--driver", "dart"]).dart == CollectConfig().dart
    path_only = parse_args(["--driver", "dart", "--dart-scale", "0.5", "--dart-fields", "vx,vy"]).dart.noise
    assert path_only[2] == 0 and np.allclose(path_only[:2], np.array(CollectConfig().dart.noise[:2]) * 0.5)
    for bad in (["--dart-delay", "-1"], ["--dart-scale", "nan"], ["--dart-fields", "vx,roll"], ["--dart-fields", ","]):
        with pytest.raises(SystemExit):
            parse_args(["--driver", "dart", *bad])


def test_avoid_side_reaches_every_expert_of_a_collection(tmp_path):
    from germ_policy.collect import DartDriver, ExpertDriver, Job, PerturbedDriver, parse_args
    from quard_sim.tasks.scenes import make_scene

    cfg = parse_args(["--avoid-side", "left", "--families", "go_avoid", "--out", str(tmp_path)]).check()
    assert cfg.avoid_side == "left" and parse_args([]).avoid_side == ""
    scene, job = make_scene("go_avoid", 5), Job(0, "go_avoid", 5)
    for driver in (ExpertDriver, PerturbedDriver, DartDriver):
        assert driver(scene, job, cfg).expert.cfg.avoid_side == "left"
    with pytest.raises(SystemExit):
        parse_args(["--avoid-side", "up"])
    with pytest.raises(ValueError, match="avoid_side"):
        replace(cfg, avoid_side="up").check()


# collect flag, its value, CollectConfig field, ExpertConfig field and value, family, bad values, error
EXPERT_OPTIONS = [
    ("--watch-target", "80", "watch_target_deg", "watch_target", math.radians(80), "go_avoid",
     (120.0, -1.0), "walk backwards"),
    ("--stop-track-gain", "2", "stop_track_gain", "stop_track_gain", 2.0, "stop", (float("nan"), -1.0),
     "stop_track_gain"),
    ("--stop-look", "0.4", "stop_look_s", "stop_look", 0.4, "stop", (float("nan"), -0.1, 6.0), "stop_look_s"),
    ("--stop-bang-bang", "0.3", "stop_bang_bang", "stop_bang_bang", 0.3, "stop", (float("nan"), -0.1, 2.0),
     "stop_bang_bang"),
    ("--avoid-margin", "0.3", "avoid_margin", "avoid_margin", 0.3, "go_avoid", (float("nan"), -0.1, 2.0),
     "avoid_margin"),
]


@pytest.mark.parametrize("flag,value,field,expert_field,expected,family,bad,error", EXPERT_OPTIONS,
                         ids=[o[0] for o in EXPERT_OPTIONS])
def test_an_expert_option_reaches_every_expert_of_a_collection(tmp_path, flag, value, field, expert_field,
                                                               expected, family, bad, error):
    from germ_policy.collect import DartDriver, ExpertDriver, Job, PerturbedDriver, parse_args
    from quard_sim.tasks.scenes import make_scene

    cfg = parse_args([flag, value, "--families", family, "--out", str(tmp_path)])
    assert getattr(cfg.check(), field) == float(value) and getattr(parse_args([]), field) == 0
    scene, job = make_scene(family, 5), Job(0, family, 5)
    for driver in (ExpertDriver, PerturbedDriver, DartDriver):
        assert getattr(driver(scene, job, cfg).expert.cfg, expert_field) == pytest.approx(expected)
    for b in bad:
        with pytest.raises(ValueError, match=error):
            replace(cfg, **{field: b}).check()


def test_stop_look_hold_reaches_the_experts_and_needs_a_look(tmp_path):
    from germ_policy.collect import DartDriver, ExpertDriver, Job, parse_args
    from quard_sim.tasks.scenes import make_scene

    cfg = parse_args(["--stop-look", "1.0", "--stop-look-hold", "--families", "stop", "--out", str(tmp_path)]).check()
    assert cfg.stop_look_hold and not parse_args([]).stop_look_hold
    scene, job = make_scene("stop", 5), Job(0, "stop", 5)
    for driver in (ExpertDriver, DartDriver):
        assert driver(scene, job, cfg).expert.cfg.stop_look_hold
    with pytest.raises(ValueError, match="stop_look_hold needs"):
        replace(cfg, stop_look_s=0.0).check()
