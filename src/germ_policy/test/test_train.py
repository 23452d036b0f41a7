import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from safetensors.torch import load_file

from _germ_testing import SMALL, ddp_worker, random_batch, small_config
from germ_policy import action_tokenizer
from germ_policy.modules.text_encoder import TextEncoder
from germ_policy.policies.germ.modeling_germ import GermModel
from germ_policy.synthetic_dataset import SyntheticEpisodeDataset, collate
from germ_policy.train import TrainConfig, TrainingObjective, parse_args

EPISODES = 3


@pytest.fixture(scope="module")
def text_cache(tmp_path_factory):
    """Embed the synthetic instructions once so that the trainer subprocesses never load the encoder."""
    cache = tmp_path_factory.mktemp("text_cache")
    ds = SyntheticEpisodeDataset(EPISODES, seed=0, image_size=(64, 64))
    TextEncoder(cache).encode([m["instruction"] for m in ds.meta])
    return cache


def trainer_cmd(out, text_cache, *extra):
    sets = [f"{k}={json.dumps(list(v) if isinstance(v, tuple) else v)}" for k, v in SMALL.items()]
    cmd = [sys.executable, "-m", "germ_policy.train", "--synthetic-episodes", str(EPISODES), "--steps", "6",
           "--batch-size", "4", "--save-every", "2", "--log-every", "1", "--warmup-steps", "3", "--threads", "1",
           "--no-progress", "--no-tensorboard", "--text-cache", str(text_cache), "--out", str(out)]
    for s in sets:
        cmd += ["--set", s]
    return cmd + list(extra)


def latest_step(run: Path) -> int:
    try:
        return json.loads((run / "latest.json").read_text())["step"]
    except (FileNotFoundError, json.JSONDecodeError):
        return 0


def final_weights(run: Path) -> dict:
    ckpt = json.loads((run / "latest.json").read_text())["checkpoint"]
    return load_file(str(run / ckpt / "model" / "model.safetensors"))


def test_killed_and_resumed_run_continues_the_same_run(tmp_path, text_cache):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    straight = tmp_path / "straight"
    subprocess.run(trainer_cmd(straight, text_cache), check=True, env=env, capture_output=True, timeout=300)

    killed = tmp_path / "killed"
    proc = subprocess.Popen(trainer_cmd(killed, text_cache), env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while latest_step(killed) < 2 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    stopped_at = latest_step(killed)
    assert 2 <= stopped_at < 6, f"the run was not killed mid-way (latest step {stopped_at})"
    out = subprocess.run(trainer_cmd(killed, text_cache, "--resume"), check=True, env=env, capture_output=True,
                         text=True, timeout=300)
    assert f"resuming {killed} at step {stopped_at}" in out.stdout

    a, b = final_weights(straight), final_weights(killed)
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=0, atol=1e-6, msg=lambda m, k=k: f"{k}: {m}")
    steps = [int(line.split(",")[0]) for line in (killed / "metrics.csv").read_text().splitlines()[1:]]
    assert steps == list(range(1, 7))
    assert (killed / "loss_curves.png").stat().st_size > 1000
    # A finished run refuses to be overwritten without --resume.
    again = subprocess.run(trainer_cmd(straight, text_cache), env=env, capture_output=True, text=True, timeout=120)
    assert again.returncode != 0 and "--resume" in again.stderr
    # A resume with other data or hyper-parameters is refused (it would not continue the same run).
    other = subprocess.run(trainer_cmd(straight, text_cache, "--resume", "--steps", "8", "--batch-size", "8"),
                           env=env, capture_output=True, text=True, timeout=120)
    assert other.returncode != 0 and "batch_size was 4, now 8" in other.stderr


def test_two_process_gloo_ddp_step_matches_single_process_gradient(tmp_path):
    ds = SyntheticEpisodeDataset(2, seed=1, image_size=(64, 64))
    b = collate([ds[i] for i in range(0, len(ds), max(1, len(ds) // 4))][:4])
    batch = {k: b[k] for k in ("images", "actions", "reward", "done", "mc_return")}
    batch["text"] = torch.randn(4, 384, generator=torch.Generator().manual_seed(0))
    torch.save(batch, tmp_path / "batch.pt")

    torch.multiprocessing.spawn(ddp_worker, args=(2, str(tmp_path / "rdv"), str(tmp_path / "batch.pt"),
                                                  str(tmp_path)), nprocs=2, join=True)
    torch.manual_seed(0)
    model = GermModel(small_config("germ", noisy_gating=False)).train()
    objective = TrainingObjective(model, TrainConfig(aux_weight=0.0))
    loss, _ = objective(batch["images"], batch["text"], batch["actions"], batch["reward"], batch["done"],
                        batch["mc_return"])
    loss.backward()
    ref = {n: p.grad for n, p in model.named_parameters() if p.grad is not None}
    g0 = torch.load(tmp_path / "grads_0.pt", weights_only=True)
    g1 = torch.load(tmp_path / "grads_1.pt", weights_only=True)
    assert len(ref) > 50
    for n, g in ref.items():
        torch.testing.assert_close(g0[n], g, rtol=1e-3, atol=1e-5, msg=lambda m, n=n: f"{n}: {m}")  # DDP averaged the two halves
        torch.testing.assert_close(g1[n], g0[n], msg=lambda m, n=n: f"{n}: {m}")


def test_cli_rejects_bad_options(tmp_path):
    with pytest.raises(SystemExit):
        parse_args(["--set", "no_such_field=3"])
    with pytest.raises(SystemExit):
        parse_args(["--model", "rt2"])
    with pytest.raises(SystemExit):
        parse_args(["--demo-ratio", "1.5"])
    with pytest.raises(SystemExit):
        parse_args(["--cache-episodes", "0"])
    with pytest.raises(SystemExit):
        parse_args(["--mc-mix", "1.5"])
    with pytest.raises(SystemExit):
        parse_args(["--model", "rt1", "--mc-mix", "0.5"])   # imitation has no TD target
    assert parse_args(["--mc-mix", "0.5"]).mc_mix == 0.5 and TrainConfig().mc_mix == 0.0
    for bad in ("0", "1.5"):
        with pytest.raises(SystemExit):
            parse_args(["--encoder-lr-scale", bad])
    with pytest.raises(SystemExit):
        parse_args(["--sidestep-keyframes"])                 # flags keyframes that weigh nothing
    assert parse_args(["--sidestep-keyframes", "--keyframe-weight", "10"]).sidestep_keyframes
    cfg = parse_args(["--data", "a", "--data", "b", "--set", "d_model=64", "--demo-ratio", "-1", "--cache-episodes", "4000"])
    assert cfg.data == ["a", "b"] and cfg.model_overrides == {"d_model": 64} and cfg.demo_ratio is None
    assert cfg.cache_episodes == 4000
    from germ_policy.train import train
    with pytest.raises(SystemExit, match="not a folder"):
        train(parse_args(["--data", str(tmp_path / "missing"), "--out", str(tmp_path / "run")]))
    with pytest.raises(SystemExit, match="unknown task families"):
        train(parse_args(["--data", f"{tmp_path}@go_nowhere", "--out", str(tmp_path / "run")]))
    with pytest.raises(SystemExit, match="missing is not a folder"):
        train(parse_args(["--data", f"{tmp_path / 'missing'}@stop", "--out", str(tmp_path / "run")]))


def test_mirror_adds_the_flipped_episodes_and_caches_their_features(tmp_path, capsys):
    """--mirror: the named families' episodes are also drawn mirrored, and warming the frozen-feature
    cache encodes their flipped frames too (else the first epoch would encode them one by one)."""
    from episode_fixtures import write_episode
    from germ_policy.data.dataset import EpisodeDataset
    from germ_policy.data.mirror import MIRROR_FAMILIES
    from germ_policy.train import build_dataset, warm_frozen_cache
    write_episode(tmp_path, "go", seed=1)
    write_episode(tmp_path, "box", family="distinguish", seed=2, instruction="Distinguish letter B.")
    assert parse_args(["--mirror"]).mirror == list(MIRROR_FAMILIES) and parse_args([]).mirror == []
    cfg = parse_args(["--data", str(tmp_path), "--mirror", "go_to,distinguish", "--no-progress"])
    assert cfg.mirror == ["go_to", "distinguish"]
    model_cfg = small_config("rt1")
    assert len(build_dataset(cfg, model_cfg)) == 40
    with pytest.raises(SystemExit):
        parse_args(["--mirror", "go_to,go_left"])
    assert "--mirror: unknown task families ['go_left']" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse_args(["--mirror-in-view-only"])
    assert "--mirror-in-view-only needs --mirror" in capsys.readouterr().err
    assert parse_args(["--mirror", "--mirror-in-view-only"]).mirror_in_view_only
    assert parse_args(["--dagger-in-view-only"]).dagger_in_view_only and not parse_args([]).dagger_in_view_only
    for mirror, frames in (((), 20), (("go_to",), 30)):   # 10 distinct frames per episode
        model = GermModel(model_cfg)
        warm_frozen_cache(model, EpisodeDataset(tmp_path, progress=False, image_size=64, mirror_families=mirror),
                          False)
        assert len(model.frozen_cache) == frames


def test_step_batches_keep_the_demo_ratio_and_split_across_ranks():
    import numpy as np
    from germ_policy.train import StepBatchSampler
    is_demo = np.zeros(1000, bool)
    is_demo[:100] = True   # 10 % demos stored, 75 % wanted
    full = list(StepBatchSampler(is_demo, 0.75, 16, seed=3, start=0, steps=300))
    frac = np.mean([i < 100 for b in full for i in b])
    assert abs(frac - 0.75) < 0.03
    resumed = list(StepBatchSampler(is_demo, 0.75, 16, seed=3, start=120, steps=300))
    assert resumed == full[120:]                                   # step k's batch depends on k only
    r0 = list(StepBatchSampler(is_demo, 0.75, 16, seed=3, start=0, steps=5, rank=0, world=2))
    r1 = list(StepBatchSampler(is_demo, 0.75, 16, seed=3, start=0, steps=5, rank=1, world=2))
    for k in range(5):
        assert sorted(r0[k] + r1[k]) == sorted(full[k]) and len(r0[k]) == 8


def test_balanced_families_are_drawn_equally_often_on_each_side():
    """--balance-families: a family with few steps is drawn as often as one with many, within the
    demos and within the sub-optimal samples, and the demo ratio still holds."""
    import numpy as np
    from germ_policy.train import StepBatchSampler, sample_weights
    is_demo = np.zeros(1000, bool)
    is_demo[:600] = True
    groups = np.array(["stop"] * 60 + ["go_to"] * 540 + ["stop"] * 300 + ["go_to"] * 100)
    w = sample_weights(is_demo, 0.75, groups)
    assert np.isclose(w.sum(), 1.0) and np.isclose(w[is_demo].sum(), 0.75)
    for side, mass in ((is_demo, 0.75), (~is_demo, 0.25)):
        for g in ("stop", "go_to"):
            assert np.isclose(w[side & (groups == g)].sum(), mass / 2)
    drawn = np.array([i for b in StepBatchSampler(is_demo, 0.75, 32, 0, 0, 400, groups=groups) for i in b])
    assert abs(np.mean(groups[drawn[is_demo[drawn]]] == "stop") - 0.5) < 0.03   # 10 % of the demo steps
    assert np.allclose(sample_weights(is_demo, 0.75), StepBatchSampler(is_demo, 0.75, 4, 0, 0, 1).weights.numpy())


def test_init_fine_tunes_from_a_checkpoints_weights(tmp_path, text_cache):
    """--init RUN: a new run (step 0, fresh optimizer) whose weights start as RUN's; lr 0 keeps them."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    base = tmp_path / "base"
    subprocess.run(trainer_cmd(base, text_cache, "--steps", "2"), check=True, env=env, capture_output=True, timeout=300)
    tuned = tmp_path / "tuned"
    out = subprocess.run(trainer_cmd(tuned, text_cache, "--steps", "2", "--init", str(base), "--lr", "0"),
                         check=True, env=env, capture_output=True, text=True, timeout=300)
    assert f"weights from {base}" in out.stdout
    a, b = final_weights(base), final_weights(tuned)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    fresh = tmp_path / "fresh"
    subprocess.run(trainer_cmd(fresh, text_cache, "--steps", "2", "--lr", "0"), check=True, env=env,
                   capture_output=True, timeout=300)
    assert not all(torch.equal(a[k], final_weights(fresh)[k]) for k in a)  # without --init: other weights

    other = subprocess.run(trainer_cmd(tmp_path / "other", text_cache, "--steps", "1", "--init", str(base),
                                       "--model", "rt1"), env=env, capture_output=True, text=True, timeout=300)
    assert other.returncode != 0 and "its model config differs" in other.stderr


def test_encoder_lr_scale_slows_only_the_pretrained_backbone_and_resumes(tmp_path, text_cache):
    """--encoder-lr-scale S: the EfficientNet's trainable layers take steps S times as large as
    without it, everything else the same steps; the extra optimizer groups survive a resume."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    base = tmp_path / "base"
    subprocess.run(trainer_cmd(base, text_cache, "--steps", "1", "--lr", "0"), check=True, env=env,
                   capture_output=True, timeout=300)
    moved = {}
    for scale in ("1", "0.01"):
        run = tmp_path / f"s{scale}"
        subprocess.run(trainer_cmd(run, text_cache, "--steps", "2", "--init", str(base), "--encoder-lr-scale", scale),
                       check=True, env=env, capture_output=True, timeout=300)
        a, b = final_weights(base), final_weights(run)
        moved[scale] = {part: sum((b[k] - a[k]).abs().sum().item() for k in a if k.startswith(prefix))
                        for part, prefix in (("backbone", "encoder.net."), ("film", "encoder.films."),
                                             ("decoder", "decoder."))}
    assert moved["1"]["backbone"] > 0 and moved["1"]["film"] > 0
    ratio = moved["0.01"]["backbone"] / moved["1"]["backbone"]
    assert 0.002 < ratio < 0.05, ratio          # Adam's early steps scale with the lr
    for part in ("film", "decoder"):
        assert moved["0.01"][part] == pytest.approx(moved["1"][part], rel=0.3)
    resumed = subprocess.run(trainer_cmd(tmp_path / "s0.01", text_cache, "--steps", "3", "--init", str(base),
                                         "--encoder-lr-scale", "0.01", "--resume"),
                             env=env, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert latest_step(tmp_path / "s0.01") == 3
    ckpt = json.loads((tmp_path / "s0.01" / "latest.json").read_text())["checkpoint"]
    groups = json.loads((tmp_path / "s0.01" / ckpt / "trainer.json").read_text())["param_groups"]
    assert sorted(g["lr_scale"] for g in groups) == [0.01, 0.01, 1.0, 1.0]


def test_keyframe_weight_weighs_the_flagged_steps():
    """--keyframe-weight K: flagged samples count K times in the batch mean; none flagged = plain mean."""
    torch.manual_seed(0)
    model = GermModel(small_config("rt1", cache_frozen_features=False)).eval()
    images, text, actions = random_batch(model.config)
    zeros = torch.zeros(2)
    plain = TrainingObjective(model, TrainConfig())
    weighted = TrainingObjective(model, TrainConfig(keyframe_weight=5.0))
    with torch.no_grad():
        def loss(objective, keyframe):
            return objective(images, text, actions, zeros, zeros, zeros, None, keyframe)[0]
        base = loss(plain, None)
        torch.testing.assert_close(loss(weighted, torch.tensor([False, False])), base)
        first = loss(weighted, torch.tensor([True, False]))
        second = loss(weighted, torch.tensor([False, True]))
        assert not torch.isclose(first, base) and not torch.isclose(first, second)
        torch.testing.assert_close((first + second) / 2, base)   # (5a + b) / 6 + (a + 5b) / 6 = a + b
        with pytest.raises(ValueError, match="keyframe"):
            loss(weighted, None)


def test_sample_weights_leave_the_zero_weight_samples_out_of_the_loss():
    """The dataset's weight 0 (a DAgger label left out) drops the sample: the loss of the batch is the
    loss of the others, also under keyframe weighting; a batch of left-out samples only costs 0."""
    torch.manual_seed(0)
    model = GermModel(small_config("rt1", cache_frozen_features=False)).eval()
    images, text, actions = random_batch(model.config)
    zeros = torch.zeros(2)
    for cfg in (TrainConfig(), TrainConfig(keyframe_weight=5.0)):
        objective = TrainingObjective(model, cfg)
        with torch.no_grad():
            def loss(i, weight, keyframe=torch.tensor([True, False])):
                return objective(images[i], text[i], actions[i], zeros[i], zeros[i], zeros[i], None, keyframe[i],
                                 weight=weight)[0]
            both = loss(slice(0, 2), None)
            torch.testing.assert_close(loss(slice(0, 2), torch.ones(2)), both)
            torch.testing.assert_close(loss(slice(0, 2), torch.tensor([0.0, 1.0])), loss(slice(1, 2), None))
            torch.testing.assert_close(loss(slice(0, 2), torch.tensor([1.0, 0.0])), loss(slice(0, 1), None))
            assert loss(slice(0, 2), torch.zeros(2)).item() == 0.0


def test_bc_weight_adds_the_demonstrations_cross_entropy_to_the_q_loss():
    """--bc-weight W: Q loss + W x the demos' cross-entropy over the Q-logits; sub-optimal samples add none."""
    torch.manual_seed(0)
    model = GermModel(small_config("germ_no_moe", cache_frozen_features=False)).eval()
    images, text, actions = random_batch(model.config)
    actions[:, action_tokenizer.TERMINATE] = 0               # a flag: only its end bins are actions
    zeros = torch.zeros(2)
    plain = TrainingObjective(model, TrainConfig())
    bc = TrainingObjective(model, TrainConfig(bc_weight=0.5))
    bc.__dict__["target"] = plain.target                     # same target net: same TD targets
    with torch.no_grad():
        def run(objective, is_demo):
            return objective(images, text, actions, zeros, zeros, zeros, None, None, is_demo)
        base, _ = run(plain, None)
        sub, m_sub = run(bc, torch.tensor([False, False]))
        demo, m_demo = run(bc, torch.tensor([True, True]))
        torch.testing.assert_close(sub, base)
        assert m_sub["bc_loss"] == 0.0 and m_demo["bc_loss"] > 0.0
        torch.testing.assert_close(demo, base + 0.5 * m_demo["bc_loss"])
        with pytest.raises(ValueError, match="is_demo"):
            run(bc, None)
    with pytest.raises(SystemExit):
        parse_args(["--model", "rt1", "--bc-weight", "0.1"])
    assert parse_args(["--bc-weight", "0.1"]).bc_weight == 0.1


def test_td_loss_and_neighbour_bins_reach_the_q_models_loss():
    """--td-loss bce: the TD and conservative terms are sigmoid cross-entropies; --neighbour-bins adds
    the data bins' neighbours to the TD term."""
    torch.manual_seed(0)
    model = GermModel(small_config("germ_no_moe", cache_frozen_features=False)).eval()
    images, text, actions = random_batch(model.config)
    actions[:, action_tokenizer.TERMINATE] = 0
    zeros = torch.zeros(2)
    mse = TrainingObjective(model, TrainConfig())
    bce = TrainingObjective(model, TrainConfig(td_loss="bce"))
    near = TrainingObjective(model, TrainConfig(neighbour_bins=8))
    bce.__dict__["target"] = near.__dict__["target"] = mse.target
    with torch.no_grad():
        loss_mse, m_mse = mse(images, text, actions, zeros, zeros, zeros)
        loss_bce, m_bce = bce(images, text, actions, zeros, zeros, zeros)
        _, m_near = near(images, text, actions, zeros, zeros, zeros)
    assert m_near["td_loss"] > m_mse["td_loss"] and m_near["target_mean"] == m_mse["target_mean"]   # + neighbours
    assert not torch.isclose(loss_mse, loss_bce)
    assert m_bce["td_loss"] != m_mse["td_loss"] and m_bce["target_mean"] == m_mse["target_mean"]
    assert m_bce["conservative_loss"] > m_mse["conservative_loss"]   # -log(1 - Q) > Q^2 / 2 on (0, 1)
    assert m_bce["td_loss"] >= 0
    assert parse_args(["--td-loss", "bce"]).td_loss == "bce"
    with pytest.raises(SystemExit):
        parse_args(["--td-loss", "huber"])
    with pytest.raises(SystemExit):
        parse_args(["--model", "rt1", "--td-loss", "bce"])
    assert parse_args(["--neighbour-bins", "8"]).neighbour_bins == 8
    for bad in (["--neighbour-bins", "-1"], ["--model", "rt1", "--neighbour-bins", "8"]):
        with pytest.raises(SystemExit):
            parse_args(bad)


def test_a_strided_history_discounts_its_transition_once_per_tick(monkeypatch):
    """history_stride=s: the next state is s ticks later, so the bootstrap is discounted by gamma^s."""
    import germ_policy.train as train
    gammas, real = [], train.q_learning_targets
    monkeypatch.setattr(train, "q_learning_targets", lambda *a: gammas.append(a[5]) or real(*a))
    zeros = torch.zeros(2)
    for stride in (1, 3):
        model = GermModel(small_config("germ_no_moe", history_stride=stride, cache_frozen_features=False))
        images, text, actions = random_batch(model.config)
        with torch.no_grad():
            TrainingObjective(model, TrainConfig(gamma=0.9))(images, text, actions, zeros, zeros, zeros)
    assert gammas == pytest.approx([0.9, 0.9 ** 3])


def test_an_uneven_history_bootstraps_from_its_own_next_window(monkeypatch):
    """history_ticks: the sample holds 2 x history images, the next state is the last history of
    them (not the window shifted by one) and one tick away (gamma^1)."""
    import germ_policy.train as train
    seen, real = [], train.q_learning_targets
    monkeypatch.setattr(train, "q_learning_targets", lambda *a: seen.append(a) or real(*a))
    model = GermModel(small_config("germ_no_moe", history=3, history_ticks=(4, 1, 0), cache_frozen_features=False))
    images, text, actions = random_batch(model.config, frames=6)
    zeros = torch.zeros(2)
    objective = TrainingObjective(model, TrainConfig(gamma=0.9))
    with torch.no_grad():
        objective(images, text, actions, zeros, zeros, zeros)
        target = objective.target.eval()
        want = target.first_dim_logits(target.frame_tokens(images[:, 3:], text))
        shifted = target.first_dim_logits(target.frame_tokens(images[:, 1:4], text))
    torch.testing.assert_close(seen[0][1], want.float())
    assert not torch.allclose(seen[0][1], shifted.float())
    assert seen[0][5] == pytest.approx(0.9)
    assert model.config.history_offsets == (4, 1, 0) and model.config.transition_ticks == 1
    assert small_config("rt1", history=3, history_stride=2).history_offsets == (4, 2, 0)


def test_init_may_unfreeze_encoder_blocks_and_starts_from_the_same_policy(tmp_path):
    """--init CKPT --set frozen_blocks=N (fewer than CKPT's): the checkpoint's FiLMs move to their
    blocks, the newly trainable blocks get identity FiLMs, and the encoder computes what it did."""
    from germ_policy.policies.germ.modeling_germ import save_pretrained
    from germ_policy.train import init_weights, warm_frozen_cache
    torch.manual_seed(0)
    no_cache = dict(cache_frozen_features=False)  # the cache rounds to fp16 at a block that moves
    src = GermModel(small_config("rt1", frozen_blocks=15, **no_cache)).eval()
    with torch.no_grad():  # a trained-looking FiLM on the one trainable block
        for p in src.encoder.films.parameters():
            p.normal_(0, 0.1)
    save_pretrained(src, tmp_path / "ckpt")
    dst = GermModel(small_config("rt1", frozen_blocks=13, **no_cache))
    objective = TrainingObjective(dst, TrainConfig())
    init_weights(str(tmp_path / "ckpt"), objective)
    assert len(dst.encoder.films) == 3 and all(
        torch.equal(a, b) for a, b in zip(dst.encoder.films[2].parameters(), src.encoder.films[0].parameters()))
    assert all(p.abs().sum() == 0 for f in dst.encoder.films[:2] for p in f.parameters())
    assert sum(p.numel() for p in dst.parameters() if p.requires_grad) > sum(
        p.numel() for p in src.parameters() if p.requires_grad)
    images, text, _ = random_batch(dst.config, frames=2)
    with torch.no_grad():
        torch.testing.assert_close(dst.eval().frame_tokens(images, text), src.frame_tokens(images, text))
    cached = GermModel(small_config("rt1", frozen_blocks=15))  # the checkpoint's frozen-feature file...
    cached.frozen_cache.fill(images.flatten(0, 1), cached.encoder.frozen_features)
    cached.frozen_cache.save(tmp_path / "fb15.safetensors", cached.frozen_tag())
    fewer = GermModel(small_config("rt1", frozen_blocks=13))
    with pytest.raises(SystemExit, match="--frozen-cache .*frozen=15.*another file"):  # ...is refused, clearly
        warm_frozen_cache(fewer, SimpleNamespace(episodes=[], episode_frames=None), False,
                          str(tmp_path / "fb15.safetensors"))
    with pytest.raises(SystemExit, match="frozen_blocks and history downwards"):  # re-freezing is refused
        init_weights(str(tmp_path / "ckpt"), TrainingObjective(GermModel(small_config("rt1", frozen_blocks=16, **no_cache)),
                                                                TrainConfig()))


def test_init_may_keep_fewer_history_images(tmp_path):
    """--init CKPT --set history=H (fewer than CKPT's): the kept frames are the most recent ones,
    with the checkpoint's position embeddings of those frames and of the action positions.
    Other history spacings and the encoder's output stride load the same weights unchanged."""
    from germ_policy.policies.germ.modeling_germ import save_pretrained
    from germ_policy.train import init_weights
    torch.manual_seed(0)
    src = GermModel(small_config("rt1", history=6, cache_frozen_features=False)).eval()
    save_pretrained(src, tmp_path / "ckpt")
    dst = GermModel(small_config("rt1", history=2, cache_frozen_features=False)).eval()
    init_weights(str(tmp_path / "ckpt"), TrainingObjective(dst, TrainConfig()))
    S = src.config.tokens_per_image
    torch.testing.assert_close(dst.pos_embed[:2 * S], src.pos_embed[4 * S:6 * S])   # frames t-1, t
    torch.testing.assert_close(dst.pos_embed[2 * S:], src.pos_embed[6 * S:])        # start + action dims
    torch.testing.assert_close(dst.head.weight, src.head.weight)
    images, text, actions = random_batch(dst.config, frames=2)
    with torch.no_grad():
        assert torch.isfinite(dst(dst.frame_tokens(images, text), actions)[0]).all()
    with pytest.raises(SystemExit, match="frozen_blocks and history downwards"):  # more history: refused
        init_weights(str(tmp_path / "ckpt"), TrainingObjective(
            GermModel(small_config("rt1", history=7, cache_frozen_features=False)), TrainConfig()))
    for spacing in (dict(history_stride=3), dict(history_ticks=(14, 8, 4, 2, 1, 0)), dict(output_stride=16)):
        spaced = GermModel(small_config("rt1", history=6, cache_frozen_features=False, **spacing))
        init_weights(str(tmp_path / "ckpt"), TrainingObjective(spaced, TrainConfig()))  # other spacing: same weights
        for (name, a), b in zip(spaced.state_dict().items(), src.state_dict().values()):
            torch.testing.assert_close(a, b, msg=name)


@pytest.mark.parametrize("model", ["germ", "rt1"])
def test_init_may_add_decoder_layers_and_starts_from_the_same_policy(tmp_path, model):
    """--init CKPT --set num_layers=N (more than CKPT's): the checkpoint's blocks, new ones on top
    that pass their input through (the same Q-values / logits), and the new blocks then learn;
    fewer layers are refused."""
    from germ_policy.policies.germ.modeling_germ import save_pretrained
    from germ_policy.train import init_weights
    torch.manual_seed(0)
    src = GermModel(small_config(model, cache_frozen_features=False)).eval()
    save_pretrained(src, tmp_path / "ckpt")
    layers = src.config.num_layers
    dst = GermModel(small_config(model, num_layers=layers + 2, cache_frozen_features=False))
    init_weights(str(tmp_path / "ckpt"), TrainingObjective(dst, TrainConfig()))
    images, text, actions = random_batch(dst.config, frames=6)
    dst.eval()
    with torch.no_grad():
        tokens = src.frame_tokens(images, text)
        torch.testing.assert_close(dst(tokens, actions)[0], src(tokens, actions)[0])
    dst.train()
    dst(tokens, actions)[0].sigmoid().mean().backward()
    new = dst.decoder.blocks[layers]
    assert new.attn.out.weight.grad.abs().sum() > 0      # the zeroed projections get gradient
    out = new.ffn.w2 if model == "germ" else new.ffn.fc2.weight
    assert out.grad.abs().sum() > 0
    with pytest.raises(SystemExit, match="num_layers upwards"):
        init_weights(str(tmp_path / "ckpt"), TrainingObjective(
            GermModel(small_config(model, num_layers=layers - 1, cache_frozen_features=False)), TrainConfig()))


def test_init_may_switch_between_q_learning_and_imitation_on_the_same_network(tmp_path):
    """germ <-> germ_no_rl: the weights carry over unchanged (same head outputs); a dense model
    cannot start from an MoE one."""
    from germ_policy.policies.germ.modeling_germ import save_pretrained
    from germ_policy.train import init_weights
    torch.manual_seed(0)
    src = GermModel(small_config("germ", cache_frozen_features=False)).eval()
    save_pretrained(src, tmp_path / "ckpt")
    dst = GermModel(small_config("germ_no_rl", cache_frozen_features=False))
    init_weights(str(tmp_path / "ckpt"), TrainingObjective(dst, TrainConfig(model="germ_no_rl")))
    images, text, actions = random_batch(dst.config, frames=6)
    dst.eval()
    with torch.no_grad():
        tokens = src.frame_tokens(images, text)
        torch.testing.assert_close(dst(tokens, actions)[0], src(tokens, actions)[0])
    with pytest.raises(SystemExit, match="differs from the requested one in"):
        init_weights(str(tmp_path / "ckpt"), TrainingObjective(
            GermModel(small_config("rt1", cache_frozen_features=False)), TrainConfig(model="rt1")))


def test_init_may_set_training_noise_anew_and_starts_from_the_same_policy(tmp_path):
    """dropout / feature_dropout carry no weights: a fine-tune may switch them on."""
    from germ_policy.policies.germ.modeling_germ import save_pretrained
    from germ_policy.train import init_weights
    torch.manual_seed(0)
    src = GermModel(small_config("germ", cache_frozen_features=False)).eval()
    save_pretrained(src, tmp_path / "ckpt")
    dst = GermModel(small_config("germ", cache_frozen_features=False, dropout=0.1, feature_dropout=0.2))
    init_weights(str(tmp_path / "ckpt"), TrainingObjective(dst, TrainConfig()))
    images, text, actions = random_batch(dst.config, frames=6)
    dst.eval()
    with torch.no_grad():
        tokens = src.frame_tokens(images, text)
        torch.testing.assert_close(dst.frame_tokens(images, text), tokens)
        torch.testing.assert_close(dst(tokens, actions)[0], src(tokens, actions)[0])
    with pytest.raises(SystemExit, match=r"differs from the requested one in \['num_heads'\]"):
        init_weights(str(tmp_path / "ckpt"), TrainingObjective(
            GermModel(small_config("germ", cache_frozen_features=False, num_heads=4)), TrainConfig()))


def test_init_may_add_the_ordinal_action_code_and_starts_from_the_same_policy(tmp_path):
    """--init CKPT --set ordinal_action_code=true: the checkpoint's weights, the code at zero (the
    same Q-values), and the code then gets gradient; it makes neighbouring bins' inputs alike."""
    from germ_policy.policies.germ.modeling_germ import save_pretrained
    from germ_policy.train import init_weights
    torch.manual_seed(0)
    src = GermModel(small_config("germ", cache_frozen_features=False)).eval()
    save_pretrained(src, tmp_path / "ckpt")
    dst = GermModel(small_config("germ", ordinal_action_code=True, cache_frozen_features=False))
    init_weights(str(tmp_path / "ckpt"), TrainingObjective(dst, TrainConfig()))
    assert dst.action_code.abs().sum() == 0
    images, text, actions = random_batch(dst.config, frames=6)
    dst.eval()
    with torch.no_grad():
        tokens = src.frame_tokens(images, text)
        torch.testing.assert_close(dst(tokens, actions)[0], src(tokens, actions)[0])
    dst(tokens, actions)[0].sigmoid().mean().backward()
    assert dst.action_code.grad.abs().sum() > 0
    with torch.no_grad():   # the code alone: bins 1 apart get nearly the same input, bins 128 apart do not
        dst.action_embed.weight.zero_()
        dst.action_code.normal_()
        bins = torch.tensor([[100, 101, 228]]).T                     # three actions, dim 0 only
        x = dst._action_inputs(bins, range(0, 1))[:, 0] - dst.pos_embed[dst.num_prefix + 1]
    cos = torch.nn.functional.cosine_similarity
    assert cos(x[0], x[1], dim=0) > 0.95 > 0.5 > cos(x[0], x[2], dim=0)


def test_init_may_add_the_spatial_position_code_and_starts_from_the_same_policy(tmp_path):
    """--init CKPT --set spatial_position=true on a checkpoint without it: every weight is the
    checkpoint's, the new code starts at zero (same tokens) and is trained; the reverse is refused."""
    from germ_policy.policies.germ.modeling_germ import save_pretrained
    from germ_policy.train import init_weights
    torch.manual_seed(0)
    src = GermModel(small_config("rt1", cache_frozen_features=False)).eval()
    save_pretrained(src, tmp_path / "ckpt")
    dst = GermModel(small_config("rt1", spatial_position=True, cache_frozen_features=False))
    init_weights(str(tmp_path / "ckpt"), TrainingObjective(dst, TrainConfig()))
    assert dst.token_learner.position.requires_grad and dst.token_learner.position.abs().sum() == 0
    images, text, _ = random_batch(dst.config, frames=2)
    with torch.no_grad():
        torch.testing.assert_close(dst.eval().frame_tokens(images, text), src.frame_tokens(images, text))
    save_pretrained(dst, tmp_path / "coded")
    with pytest.raises(SystemExit, match="switched on may differ"):
        init_weights(str(tmp_path / "coded"), TrainingObjective(
            GermModel(small_config("rt1", cache_frozen_features=False)), TrainConfig()))


def test_grounding_loss_trains_a_head_on_the_image_tokens_and_resumes(tmp_path, text_cache):
    """--grounding-weight (and --pass-weight): the target-place head learns from bag labels, is
    saved, and a resumed run restores it; without bags (synthetic data) it is a clear error."""
    from episode_fixtures import write_episode
    from quard_sim.tasks.scenes import episode_scene
    scene = episode_scene("go_to", 11)
    TextEncoder(text_cache).encode([scene.instruction])
    bags = tmp_path / "bags"
    write_episode(bags, "turning", family="go_to", seed=11, instruction=scene.instruction, seconds=6.0,
                  spin=2 * math.pi / 300)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run = tmp_path / "run"

    def cmd(steps, *extra):
        c = trainer_cmd(run, text_cache, "--steps", str(steps), "--save-every", "1", "--grounding-weight", "1.0",
                        "--pass-weight", "1.0", "--model", "rt1", "--demo-ratio", "-1", *extra)
        i = c.index("--synthetic-episodes")
        return c[:i] + ["--data", str(bags)] + c[i + 2:]

    subprocess.run(cmd(2), check=True, env=env, capture_output=True, timeout=300)
    rows = (run / "metrics.csv").read_text().splitlines()
    assert "grounding_loss" in rows[0] and "grounding_accuracy" in rows[0] and "pass_loss" in rows[0]
    ckpt = run / json.loads((run / "latest.json").read_text())["checkpoint"]
    head = load_file(str(ckpt / "grounding_head.safetensors"))
    assert head["weight"].shape == (4, SMALL["tokens_per_image"] * SMALL["d_model"])
    from germ_policy.train import load_place_head
    _, loaded = load_place_head(run)                 # what the grounding benchmarks read
    assert torch.equal(loaded.weight, head["weight"])
    passing = load_file(str(ckpt / "pass_head.safetensors"))
    assert passing["weight"].shape == (3, small_config("rt1").history * SMALL["tokens_per_image"] * SMALL["d_model"])
    assert not {"grounding_head.weight", "pass_head.weight"} & set(final_weights(run))   # not part of the policy
    out = subprocess.run(cmd(3, "--resume"), check=True, env=env, capture_output=True, text=True, timeout=300)
    assert f"resuming {run} at step 2" in out.stdout
    changed = subprocess.run(cmd(4, "--resume", "--grounding-weight", "0.5"), env=env, capture_output=True,
                             text=True, timeout=300)
    assert changed.returncode != 0 and "grounding_weight was 1.0" in changed.stderr
    for flag in ("--grounding-weight", "--pass-weight", "--swap-grounding-weight"):
        synthetic = subprocess.run(trainer_cmd(tmp_path / "syn", text_cache, "--grounding-weight", "1", flag, "1"), env=env,
                                   capture_output=True, text=True, timeout=300)
        assert synthetic.returncode != 0 and "need episode bags" in synthetic.stderr
    plain = tmp_path / "plain"
    subprocess.run(trainer_cmd(plain, text_cache, "--steps", "1"), check=True, env=env, capture_output=True, timeout=300)
    with pytest.raises(SystemExit, match="no grounding_head"):
        load_place_head(plain)


def test_swap_grounding_trains_from_bags_and_needs_the_grounding_loss(tmp_path, text_cache):
    from episode_fixtures import write_episode
    from germ_policy.data.grounding_labels import named_others
    from quard_sim.tasks.scenes import episode_scene
    scene = episode_scene("go_to", 11)
    TextEncoder(text_cache).encode([scene.instruction] + [t for t, _ in named_others("go_to", 11, scene.instruction)])
    bags = tmp_path / "bags"
    write_episode(bags, "turning", family="go_to", seed=11, instruction=scene.instruction, seconds=6.0,
                  spin=2 * math.pi / 300)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}

    def cmd(run, *extra):
        c = trainer_cmd(run, text_cache, "--steps", "2", "--model", "rt1", "--demo-ratio", "-1", *extra)
        i = c.index("--synthetic-episodes")
        return c[:i] + ["--data", str(bags)] + c[i + 2:]

    subprocess.run(cmd(tmp_path / "run", "--grounding-weight", "1", "--swap-grounding-weight", "1"), check=True,
                   env=env, capture_output=True, timeout=300)
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    assert "swap_grounding_loss" in rows[0] and "swap_grounding_accuracy" in rows[0]
    alone = subprocess.run(cmd(tmp_path / "alone", "--swap-grounding-weight", "1"), env=env, capture_output=True,
                           text=True, timeout=300)
    assert alone.returncode != 0 and "needs --grounding-weight" in alone.stderr


def _auxiliary_setup(**train):
    """A small rt1, its objective with these TrainConfig fields, and the tokens of 2 random samples."""
    torch.manual_seed(0)
    cfg = small_config("rt1")
    model = GermModel(cfg).train()
    objective = TrainingObjective(model, TrainConfig(aux_weight=0.0, **train))
    images = torch.randint(0, 256, (2, cfg.history + 1, 64, 64, 3), dtype=torch.uint8)
    return cfg, model, objective, model.frame_tokens(images[:, :cfg.history], torch.randn(2, cfg.text_dim))


def test_grounding_loss_reaches_the_encoder():
    """The auxiliary loss alone sends gradient into FiLM / TokenLearner, ignoring unlabelled frames."""
    cfg, model, objective, tokens = _auxiliary_setup(grounding_weight=1.0)
    labels = torch.full((2, cfg.history), -1)
    labels[0, -1] = 2
    ce, acc = objective._grounding_loss(tokens, labels)
    ce.backward()
    assert objective.grounding_head.weight.grad.abs().sum() > 0
    assert next(model.token_learner.parameters()).grad is not None
    logits = objective.grounding_head(tokens[0, -1].flatten().detach())
    assert ce.item() == pytest.approx(torch.nn.functional.cross_entropy(logits[None], torch.tensor([2])).item(), rel=1e-5)
    none, _ = objective._grounding_loss(tokens.detach(), torch.full((2, cfg.history), -1))
    assert none.item() == 0.0


def test_swap_grounding_scores_the_current_frame_under_the_other_words():
    """--swap-grounding-weight: the grounding head on the current frame encoded with another
    instruction, against that object's place; the words change the loss, the gradient reaches
    FiLM, unlabelled samples add nothing, and it needs the grounding loss's head."""
    cfg, model, objective, _ = _auxiliary_setup(grounding_weight=1.0, swap_grounding_weight=1.0)
    with torch.no_grad():   # FiLM starts as the identity, which ignores the words
        for p in model.encoder.films.parameters():
            p.normal_(0, 0.1)
    frame = torch.randint(0, 256, (2, 1, 64, 64, 3), dtype=torch.uint8)
    words, other_words = torch.randn(2, cfg.text_dim), torch.randn(2, cfg.text_dim)
    ce, _ = objective._swap_grounding_loss(frame, words, torch.tensor([2, -1]))
    ce.backward()
    assert model.encoder.films[0].gamma.weight.grad.abs().sum() > 0
    logits = objective.grounding_head(model.frame_tokens(frame[:1], words[:1])[0, 0].flatten().detach())
    assert ce.item() == pytest.approx(torch.nn.functional.cross_entropy(logits[None], torch.tensor([2])).item(), rel=1e-5)
    other, _ = objective._swap_grounding_loss(frame, other_words, torch.tensor([2, -1]))
    assert abs(other.item() - ce.item()) > 1e-4
    none, _ = objective._swap_grounding_loss(frame, words, torch.tensor([-1, -1]))
    assert none.item() == 0.0
    with pytest.raises(ValueError, match="other_text and other_place"):
        objective._swap_grounding_loss(frame, None, None)
    with pytest.raises(ValueError, match="swap_grounding_weight needs grounding_weight"):
        TrainingObjective(model, TrainConfig(swap_grounding_weight=1.0))


def test_pass_loss_reads_the_whole_history_and_reaches_the_encoder():
    """--pass-weight: one label per sample (the ball's pass side, 1..3, or -1) scored by a head on
    all state frames' tokens; an older frame's tokens change its logits, unlabelled samples
    add nothing."""
    _, model, objective, tokens = _auxiliary_setup(pass_weight=1.0)
    ce, _ = objective._pass_loss(tokens, torch.tensor([3, -1]))       # right: class 2
    ce.backward()
    assert objective.pass_head.weight.grad.abs().sum() > 0
    assert next(model.token_learner.parameters()).grad is not None
    logits = objective.pass_head(tokens[0].flatten().detach())
    assert ce.item() == pytest.approx(torch.nn.functional.cross_entropy(logits[None], torch.tensor([2])).item(), rel=1e-5)
    older = tokens[0].detach().clone()
    older[0] += 1.0                                                   # the oldest frame only
    assert not torch.allclose(objective.pass_head(older.flatten()), logits)
    none, _ = objective._pass_loss(tokens.detach(), torch.tensor([-1, -1]))
    assert none.item() == 0.0
    with pytest.raises(ValueError, match="ball_pass labels"):
        objective._pass_loss(tokens, None)


def test_the_place_token_starts_as_the_checkpoint_and_feeds_the_named_place_to_the_action_head(tmp_path):
    """--init CKPT --set place_token=true: same Q-values at the start (the embedding is zero); the
    grounding loss trains the model's own place head (no separate one); once the embedding is
    trained, what that head says about the current frame changes the action logits."""
    from germ_policy.policies.germ.modeling_germ import save_pretrained
    from germ_policy.train import init_weights
    torch.manual_seed(0)
    src = GermModel(small_config("germ", cache_frozen_features=False)).eval()
    save_pretrained(src, tmp_path / "ckpt")
    dst = GermModel(small_config("germ", place_token=True, cache_frozen_features=False))
    objective = TrainingObjective(dst, TrainConfig(grounding_weight=1.0, aux_weight=0.0))
    init_weights(str(tmp_path / "ckpt"), objective)
    assert objective.grounding_head is None and dst.place_embed.weight.abs().sum() == 0
    images, text, actions = random_batch(dst.config, frames=6)
    dst.eval()
    with torch.no_grad():
        tokens = src.frame_tokens(images, text)
        torch.testing.assert_close(dst(tokens, actions)[0], src(tokens, actions)[0])
    labels = torch.full((tokens.shape[0], dst.config.history), -1)
    labels[:, -1] = 1
    ce, _ = objective._grounding_loss(tokens, labels)
    ce.backward()
    assert dst.place_head.weight.grad.abs().sum() > 0
    dst.zero_grad()
    dst(tokens, actions)[0].sigmoid().mean().backward()
    assert dst.place_embed.weight.grad.abs().sum() > 0          # the action loss reaches the embedding
    with torch.no_grad():
        dst.place_embed.weight.normal_()
        base = dst(tokens, actions)[0]
        dst.place_head.bias[:] = torch.tensor([0.0, 0.0, 0.0, 50.0])   # "right" in every frame
        right = dst(tokens, actions)[0]
    assert not torch.allclose(base, right)
    with pytest.raises(ValueError, match="place_token needs grounding_weight"):
        TrainingObjective(dst, TrainConfig(grounding_weight=0.0))
    with pytest.raises(ValueError, match="place_token=True"):
        src.place_logits(tokens)
    big = GermModel(small_config("germ", place_token=True, place_embed_std=0.5, cache_frozen_features=False))
    init_weights(str(tmp_path / "ckpt"), TrainingObjective(big, TrainConfig(grounding_weight=1.0)))
    assert big.place_embed.weight.std().item() == pytest.approx(0.5, rel=0.2)   # a start at token scale
    with pytest.raises(ValueError, match="place_embed_std"):
        small_config("germ", place_token=True, place_embed_std=float("nan"))


def test_init_may_add_ego_motion_and_its_poses_reach_both_states_of_the_target(tmp_path):
    """--init CKPT --set ego_motion=true: the checkpoint's Q-values to start with (the embedding's
    output at zero), then the embedding learns; the TD target reads the next state's own poses."""
    from germ_policy.policies.germ.modeling_germ import save_pretrained
    from germ_policy.train import init_weights
    torch.manual_seed(0)
    src = GermModel(small_config("germ", cache_frozen_features=False)).eval()
    save_pretrained(src, tmp_path / "ckpt")
    dst = GermModel(small_config("germ", ego_motion=True, cache_frozen_features=False))
    objective = TrainingObjective(dst, TrainConfig())
    init_weights(str(tmp_path / "ckpt"), objective)
    images, text, actions = random_batch(dst.config, frames=7)
    poses = torch.randn(images.shape[0], 7, 3)
    with torch.no_grad():
        tokens = src.frame_tokens(images[:, :6], text)
        dst.eval()
        torch.testing.assert_close(dst(dst.add_ego_motion(tokens, poses[:, :6]), actions)[0], src(tokens, actions)[0])
    dst.train()
    zeros = torch.zeros(images.shape[0])
    loss, _ = objective(images, text, actions, zeros, zeros, zeros, poses=poses)
    loss.backward()
    assert dst.ego_embed[2].weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="poses"):
        objective(images, text, actions, zeros, zeros, zeros)
    with torch.no_grad():   # the target network: moving only the next state's last frame changes the loss
        objective.target.ego_embed[2].weight.normal_()
        dst.eval()
        later = poses.clone()
        later[:, -1] += 0.5
        a = objective(images, text, actions, zeros, zeros, zeros, poses=poses)[0]
        b = objective(images, text, actions, zeros, zeros, zeros, poses=later)[0]
    assert not torch.isclose(a, b)


def test_velocity_grid_trains_on_the_snapped_actions():
    """--velocity-grid: the loss is the plain loss of the batch with its vx / vy / wz snapped to the grid."""
    torch.manual_seed(0)
    model = GermModel(small_config("germ", cache_frozen_features=False)).eval()
    images, text, actions = random_batch(model.config)
    zeros = torch.zeros(len(actions))
    snapped = torch.from_numpy(action_tokenizer.snap_to_grid(actions.numpy()))
    assert not torch.equal(snapped, actions)
    plain = TrainingObjective(model, TrainConfig())
    grid = TrainingObjective(model, TrainConfig(velocity_grid=True))
    grid.target.load_state_dict(plain.target.state_dict())
    with torch.no_grad():
        on_grid = grid(images, text, actions, zeros, zeros, zeros)[0]
        torch.testing.assert_close(on_grid, plain(images, text, snapped, zeros, zeros, zeros)[0])
        assert not torch.isclose(on_grid, plain(images, text, actions, zeros, zeros, zeros)[0])
    assert parse_args(["--synthetic-episodes", "2", "--velocity-grid"]).velocity_grid
    assert not parse_args(["--synthetic-episodes", "2"]).velocity_grid
