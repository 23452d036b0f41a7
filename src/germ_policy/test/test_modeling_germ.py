import json

import numpy as np
import pytest
import torch

from _germ_testing import random_batch, small_config
from germ_policy.policies.germ.configuration_germ import GermConfig
from germ_policy.policies.germ.modeling_germ import (GermModel, GermPolicy, load_pretrained, resolve_checkpoint,
                                                      save_pretrained)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return GermModel(small_config("germ")).eval()


def test_dim_i_sees_the_bins_of_earlier_dims_only(model):
    images, text, actions = random_batch(model.config, frames=6)
    tokens = model.frame_tokens(images, text)
    with torch.no_grad():
        base, _ = model(tokens, actions)
        changed = actions.clone()
        changed[:, 3] = (changed[:, 3] + 100) % 256
        new, _ = model(tokens, changed)
    torch.testing.assert_close(new[:, :4], base[:, :4])          # dims 0..3 cannot see dim 3's bin
    assert (new[:, 4] - base[:, 4]).abs().max() > 1e-4           # dim 4 is conditioned on it
    assert (new[:, 5:] - base[:, 5:]).abs().max() > 1e-4


def test_greedy_decode_with_kv_cache_matches_full_forward(model):
    images, text, _ = random_batch(model.config, batch=3, frames=6)
    tokens = model.frame_tokens(images, text)
    bins, logits = model.greedy_decode(tokens)
    assert bins.shape == (3, 12) and bins.dtype == torch.int64
    with torch.no_grad():
        full, _ = model(tokens, bins)   # teacher-forced on the decoded bins, no cache
    torch.testing.assert_close(logits, full, rtol=1e-4, atol=1e-4)
    assert torch.equal(full.masked_fill(~model.valid_bins, float("-inf")).argmax(-1), bins)
    term = list(model.config.action_order).index(11)
    assert set(bins[:, term].tolist()) <= {0, 255}     # terminate is a flag: only its two end bins


def test_decoding_runs_without_onednn_and_restores_the_setting(model, monkeypatch):
    images, text, _ = random_batch(model.config, batch=1, frames=6)
    tokens = model.frame_tokens(images, text)
    seen = []
    decoder_forward = model.decoder.forward
    monkeypatch.setattr(model.decoder, "forward",
                        lambda *a, **k: (seen.append(torch.backends.mkldnn.enabled), decoder_forward(*a, **k))[1])
    assert torch.backends.mkldnn.enabled
    model.greedy_decode(tokens)
    model.beam_decode(tokens, 2)
    assert len(seen) == 2 * 12 and not any(seen)         # every decoder call, greedy and beam
    assert torch.backends.mkldnn.enabled                 # restored for the encoder's convolutions
    with pytest.raises(ValueError, match="beam width"):
        model.beam_decode(tokens, 0)
    assert torch.backends.mkldnn.enabled                 # also after an error


def test_frozen_feature_cache_gives_the_same_tokens():
    torch.manual_seed(0)
    cfg = small_config("rt1")
    cached = GermModel(cfg).eval()
    plain = GermModel(GermConfig.from_dict({**cfg.to_dict(), "cache_frozen_features": False})).eval()
    plain.load_state_dict(cached.state_dict())
    images, text, _ = random_batch(cfg, frames=6)
    images[:, 1] = images[:, 0]  # repeated frames are looked up once
    with torch.no_grad():
        a = cached.frame_tokens(images, text)
        b = cached.frame_tokens(images, text)
        c = plain.frame_tokens(images, text)
    assert cached.frozen_cache.misses == 2 * 5 and cached.frozen_cache.hits == 2 * 6 + 2
    torch.testing.assert_close(a, b)
    torch.testing.assert_close(a, c, rtol=2e-3, atol=2e-3)  # cache stores float16


def test_feature_dropout_drops_frozen_channels_in_training_only():
    torch.manual_seed(0)
    cfg = small_config("rt1", feature_dropout=0.5)
    model = GermModel(cfg)
    images, text, _ = random_batch(cfg, frames=2)
    model.train()
    with torch.no_grad():
        a, b = model.frame_tokens(images, text), model.frame_tokens(images, text)
    assert not torch.allclose(a, b)                  # a fresh channel mask per call
    model.eval()
    with torch.no_grad():
        torch.testing.assert_close(model.frame_tokens(images, text), model.frame_tokens(images, text))
    plain = GermModel(small_config("rt1")).train()   # default 0: training tokens are deterministic
    with torch.no_grad():
        torch.testing.assert_close(plain.frame_tokens(images, text), plain.frame_tokens(images, text))
    with pytest.raises(ValueError, match="feature_dropout"):
        small_config("rt1", feature_dropout=1.0)


def test_save_load_round_trip(tmp_path, model):
    images, text, actions = random_batch(model.config, frames=6)
    save_pretrained(model, tmp_path / "ckpt", extra={"step": 3})
    loaded = load_pretrained(tmp_path / "ckpt").eval()
    assert loaded.config == model.config
    assert json.loads((tmp_path / "ckpt" / "config.json").read_text())["step"] == 3
    with torch.no_grad():
        torch.testing.assert_close(loaded(loaded.frame_tokens(images, text), actions)[0],
                                   model(model.frame_tokens(images, text), actions)[0])
    save_pretrained(model, tmp_path / "ckpt")  # overwriting an existing checkpoint works
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]


def test_bad_inputs_and_checkpoints_raise_clear_errors(tmp_path, model):
    images, text, actions = random_batch(model.config, frames=6)
    tokens = model.frame_tokens(images, text)
    with pytest.raises(ValueError, match="uint8"):
        model.frame_tokens(images.float(), text)
    with pytest.raises(ValueError, match="text"):
        model.frame_tokens(images, text[:, :10])
    with pytest.raises(ValueError, match="actions"):
        model(tokens, actions[:, :5])
    with pytest.raises(ValueError, match="bins"):
        model(tokens, actions + 300)
    with pytest.raises(ValueError, match="images"):
        model(model.frame_tokens(images[:, :3], text), actions)
    with pytest.raises(FileNotFoundError):
        resolve_checkpoint(tmp_path)
    save_pretrained(model, tmp_path / "step_0000200" / "model")   # a training run's checkpoint
    assert resolve_checkpoint(tmp_path / "step_0000200") == tmp_path / "step_0000200" / "model"
    with pytest.raises(ValueError, match="model must be one of"):
        small_config("rt2")


class _FixedText:
    """Deterministic stand-in for the 8 s sentence-encoder load (the real one is tested separately)."""

    def encode(self, texts):
        return torch.stack([torch.randn(384, generator=torch.Generator().manual_seed(len(t))) for t in texts])


def test_policy_act_returns_bins_and_a_safe_command(tmp_path, model):
    from low_level_ctrl import command_space as cs
    save_pretrained(model, tmp_path / "run" / "checkpoints" / "step_0000001" / "model")
    (tmp_path / "run" / "latest.json").write_text(json.dumps({"checkpoint": "checkpoints/step_0000001", "step": 1}))
    policy = GermPolicy.load(tmp_path / "run", text_encoder=_FixedText())
    frames = np.random.default_rng(0).integers(0, 256, (6, 40, 50, 3), dtype=np.uint8)
    bins, vec = policy.act(frames, "Go to the red cube slowly with a trotting gait.")
    assert bins.shape == (12,) and bins.dtype == np.int64 and vec.shape == (12,)
    np.testing.assert_array_equal(cs.clamp(vec), vec)
    again, _ = policy.act(frames, "Go to the red cube slowly with a trotting gait.")  # from the token cache
    np.testing.assert_array_equal(bins, again)
    with pytest.raises(ValueError, match="uint8"):
        policy.act(frames[:5], "go")
    with pytest.raises(ValueError, match="instruction"):
        policy.act(frames, "  ")


def test_sample_logits_teacher_force_the_samples_own_bins(model):
    policy = GermPolicy(model, _FixedText(), numpy_decode=False)
    rng = np.random.default_rng(1)
    item = {"images": torch.from_numpy(rng.integers(0, 256, (7, 64, 64, 3), dtype=np.uint8)),   # + next state
            "instruction": "Go to the red cube slowly with a trotting gait.",
            "actions": torch.from_numpy(rng.integers(0, 256, 12))}
    logits = policy.sample_logits(item)
    assert logits.shape == (12, 256)
    with torch.no_grad():
        tokens = model.frame_tokens(item["images"][None, :6], _FixedText().encode([item["instruction"]]))
        direct, _ = model(tokens, model.to_decode_order(item["actions"][None]))
    torch.testing.assert_close(logits, direct[0])
    item["images"][6] = 0                                   # the next state's frame is not read
    torch.testing.assert_close(policy.sample_logits(item), logits)
    order = list(model.config.action_order)
    item["actions"][order[3]] = (item["actions"][order[3]] + 100) % 256
    changed = policy.sample_logits(item)
    torch.testing.assert_close(changed[:4], logits[:4])     # decode dims 0..3 do not see their own bin
    assert (changed[4] - logits[4]).abs().max() > 1e-4      # dim 4 is conditioned on it


class _CountingText(_FixedText):
    """Counts model loads and encodes, as the sentence encoder would do them."""

    def __init__(self):
        self.loads, self.encoded = 0, []

    def load_model(self):
        self.loads += 1

    def encode(self, texts):
        self.encoded += list(texts)
        return super().encode(texts)


def test_warm_up_loads_the_text_model_and_leaves_no_trace(model):
    """policy_node calls warm_up at start-up: the sentence model is loaded then, no
    instruction is encoded (nothing lands in the embedding cache) and the first real
    decision is the one a fresh policy makes."""
    text = _CountingText()
    policy = GermPolicy(model, text_encoder=text)
    policy.warm_up()
    assert text.loads == 1 and text.encoded == [] and len(policy._tokens) == 0
    frames = np.random.default_rng(1).integers(0, 256, (6, 40, 50, 3), dtype=np.uint8)
    fresh = GermPolicy(model, text_encoder=_FixedText()).act(frames, "Go to the red cube.")[0]
    np.testing.assert_array_equal(policy.act(frames, "Go to the red cube.")[0], fresh)


def test_batched_fill_and_shared_file_match_the_per_frame_cache(tmp_path):
    torch.manual_seed(0)
    cfg = small_config("rt1")
    per_frame = GermModel(cfg).train()   # train(): the frozen BatchNorms must still use their statistics
    filled = GermModel(cfg).train()
    filled.load_state_dict(per_frame.state_dict())
    images, text, _ = random_batch(cfg, frames=6)
    flat = images.reshape(-1, *images.shape[2:])
    assert filled.frozen_cache.fill(flat, filled.encoder.frozen_features, chunk=4) == len(flat)
    assert filled.frozen_cache.fill(flat, filled.encoder.frozen_features) == 0   # nothing left to do
    path = tmp_path / "runs" / "new" / "frozen.safetensors"  # folders created as needed
    filled.frozen_cache.save(path, filled.frozen_tag())
    shared = GermModel(cfg).train()
    shared.load_state_dict(per_frame.state_dict())
    assert shared.frozen_cache.load(path, shared.frozen_tag()) == len(flat)
    with torch.no_grad():
        a = per_frame.frame_tokens(images, text)
        b = shared.frame_tokens(images, text)
    assert shared.frozen_cache.misses == 0
    torch.testing.assert_close(a, b, rtol=5e-3, atol=5e-3)
    with pytest.raises(ValueError, match="frozen features of encoder"):
        shared.frozen_cache.load(path, "efficientnet-b3|other")
    finer = GermModel(small_config("rt1", output_stride=16))   # another map size: its own file
    with pytest.raises(ValueError, match="frozen features of encoder"):
        finer.frozen_cache.load(path, finer.frozen_tag())


def test_presets_decode_terminate_first_and_the_policy_answers_in_command_order():
    from germ_policy import action_tokenizer
    torch.manual_seed(0)
    model = GermModel(small_config("rt1")).eval()
    assert model.config.action_order[0] == action_tokenizer.TERMINATE
    cmd = torch.arange(12)[None] * 10
    dec = model.to_decode_order(cmd)
    assert dec[0, 0] == cmd[0, action_tokenizer.TERMINATE] and torch.equal(model.to_command_order(dec), cmd)
    # terminate (decode position 0) cannot see the velocity bins; the velocities see terminate
    images, text, actions = random_batch(model.config, frames=6)
    tokens = model.frame_tokens(images, text)
    with torch.no_grad():
        base, _ = model(tokens, actions)
        changed = actions.clone()
        changed[:, 1:4] = (changed[:, 1:4] + 100) % 256      # vx, vy, wz in decode order
        new, _ = model(tokens, changed)
    torch.testing.assert_close(new[:, :2], base[:, :2])
    # the policy maps decoded bins back: its terminate is the model's first decision
    policy = GermPolicy(model)
    frames = images[0].numpy()
    bins, vec = policy.act(frames, "Go to the red cube.")
    dec_bins, _ = model.greedy_decode(model.frame_tokens(images[:1], policy.text_encoder.encode(["Go to the red cube."])))
    assert bins[action_tokenizer.TERMINATE] == dec_bins[0, 0] and bins[0] == dec_bins[0, 1]


def test_checkpoints_without_an_action_order_load_in_command_order():
    d = small_config("germ").to_dict()
    d.pop("action_order")
    assert GermConfig.from_dict(d).action_order == tuple(range(12))
    with pytest.raises(ValueError, match="permutation"):
        small_config("germ", action_order=[0] * 12)


@pytest.mark.parametrize("model_name", ["germ", "rt1"])
def test_smoothed_decoding_prefers_a_plateau_to_a_lone_spike(model_name):
    model = GermModel(small_config(model_name)).eval()
    K = model.config.num_bins
    vx = 1                                   # decode position of vx (terminate decodes first)
    logits = torch.full((1, K), -3.0)
    logits[0, 40] = 3.0                      # a lone spike
    logits[0, 121:126] = 2.5                 # a plateau (5 bins) of slightly lower ones
    assert model._argmax(logits, vx).item() == 40
    assert model._argmax(logits, vx, smooth_bins=2).item() == 123
    # Invalid bins are never chosen: terminate (decode position 0) takes only its two bins.
    term = torch.full((1, K), 5.0)
    term[0, 0], term[0, K - 1] = -1.0, 0.0
    assert model._argmax(term, 0, smooth_bins=3).item() == K - 1
    # The option reaches the decoder through the policy, and 0 is the plain argmax.
    images, text, _ = random_batch(model.config, frames=6)
    tokens = model.frame_tokens(images[:1], text[:1])
    plain, _ = model.greedy_decode(tokens)
    torch.testing.assert_close(model.greedy_decode(tokens, smooth_bins=0)[0], plain)
    with pytest.raises(ValueError, match="smooth_bins"):
        GermPolicy(model, smooth_bins=-1)


@pytest.mark.parametrize("model_name", ["germ", "rt1"])
def test_beam_search_finds_the_best_whole_action_and_width_1_is_greedy(model_name):
    torch.manual_seed(1)
    # 3 dims x 4 bins: a beam of 4 x 4 keeps every 2-dim prefix, so it must find the exact best
    # of all 64 actions, scored as the beam scores them (Q of the last dim / summed log-prob).
    model = GermModel(small_config(model_name, action_dims=3, num_bins=4, action_order=(0, 1, 2))).eval()
    images, text, _ = random_batch(model.config, batch=3, frames=6)
    tokens = model.frame_tokens(images, text)
    every = torch.cartesian_prod(*[torch.arange(4)] * 3)                    # [64, 3]
    with torch.no_grad():
        for b in range(3):
            logits, _ = model(tokens[b:b + 1].expand(64, -1, -1, -1), every)
            if model.config.use_q_learning:
                value = logits[:, -1].sigmoid().gather(1, every[:, -1:])[:, 0]
            else:
                value = logits.log_softmax(-1).gather(2, every[..., None])[..., 0].sum(1)
            bins, score = model.beam_decode(tokens[b:b + 1], width=16)
            torch.testing.assert_close(score[0], value.max())
            assert torch.equal(bins[0], every[value.argmax()])
    # On the real action space: width 1 is the greedy decode, and wider beams keep to valid bins.
    model = GermModel(small_config(model_name)).eval()
    tokens = model.frame_tokens(*random_batch(model.config, batch=2, frames=6)[:2])
    greedy, _ = model.greedy_decode(tokens)
    assert torch.equal(model.beam_decode(tokens, 1)[0], greedy)
    wide, _ = model.beam_decode(tokens, 8)
    assert model.valid_bins.gather(1, wide.T).all()
    assert model.config.action_order[0] == 11 and torch.equal(wide[:, 0], greedy[:, 0])  # terminate: not searched
    policy = GermPolicy(model, beam_width=8)
    bins, command = policy.act(np.zeros((6, 64, 64, 3), np.uint8), "Go to the red cube.")
    assert bins.shape == (12,) and np.isfinite(command).all()
    with pytest.raises(ValueError, match="beam"):
        GermPolicy(model, beam_width=0)


def test_relative_poses_are_each_frame_seen_from_the_last_one():
    from germ_policy.policies.germ.modeling_germ import EGO_SCALE, relative_poses
    # The robot walked 1 m along +y (heading +y, yaw pi/2), then turned to yaw -pi + 0.1.
    poses = torch.tensor([[0.0, 0.0, np.pi / 2], [0.0, 1.0, np.pi / 2], [0.0, 1.0, -np.pi + 0.1]])
    rel = relative_poses(poses) / torch.tensor(EGO_SCALE)
    torch.testing.assert_close(rel[-1], torch.zeros(3))
    # The start is 1 m along the world's -y from the last pose: in the body axes of a robot facing
    # nearly -x that is nearly all to its left (+y); the yaw offset wraps into [-pi, pi).
    c, s = np.cos(-np.pi + 0.1), np.sin(-np.pi + 0.1)
    torch.testing.assert_close(rel[0, :2], torch.tensor([c * 0 + s * -1.0, -s * 0 + c * -1.0], dtype=torch.float32))
    assert rel[0, 2].item() == pytest.approx(np.pi / 2 - (-np.pi + 0.1) - 2 * np.pi, abs=1e-5)
    assert rel[1, 2].item() == pytest.approx(rel[0, 2].item()) and -np.pi <= rel[0, 2].item() < np.pi
    # The same walk anywhere else and facing anywhere else gives the same relative poses.
    moved = poses.clone()
    moved[:, 2] += 0.7
    rot = torch.tensor([[np.cos(0.7), -np.sin(0.7)], [np.sin(0.7), np.cos(0.7)]], dtype=torch.float32)
    moved[:, :2] = poses[:, :2] @ rot.T + torch.tensor([3.0, -2.0])
    torch.testing.assert_close(relative_poses(moved), relative_poses(poses), atol=1e-5, rtol=0)


def test_ego_motion_starts_as_the_model_without_it_and_then_reads_the_poses():
    torch.manual_seed(0)
    plain = GermModel(small_config("germ")).eval()
    ego = GermModel(small_config("germ", ego_motion=True)).eval()
    missing, unexpected = ego.load_state_dict(plain.state_dict(), strict=False)
    assert unexpected == [] and all(k.startswith("ego_embed.") for k in missing) and missing
    images, text, actions = random_batch(ego.config, frames=6)
    tokens = plain.frame_tokens(images, text)
    poses = torch.randn(tokens.shape[0], 6, 3)
    assert plain.add_ego_motion(tokens, None) is tokens          # a model of images and language
    with torch.no_grad():
        torch.testing.assert_close(ego(ego.add_ego_motion(tokens, poses), actions)[0], plain(tokens, actions)[0])
        ego.ego_embed[2].weight.normal_()                        # as training moves it
        a = ego(ego.add_ego_motion(tokens, poses), actions)[0]
        b = ego(ego.add_ego_motion(tokens, poses.flip(1)), actions)[0]
    assert (a - b).abs().max() > 1e-3
    with pytest.raises(ValueError, match="poses"):
        ego.add_ego_motion(tokens, None)
    with pytest.raises(ValueError, match="poses"):
        ego.add_ego_motion(tokens, poses[:, :5])


def test_an_ego_motion_policy_needs_finite_poses():
    torch.manual_seed(0)
    policy = GermPolicy(GermModel(small_config("germ", ego_motion=True)), text_encoder=_FixedText())
    assert policy.ego_motion
    frames = np.random.default_rng(0).integers(0, 256, (6, 40, 50, 3), dtype=np.uint8)
    poses = np.zeros((6, 3))
    bins, vec = policy.act(frames, "Stop the red ball.", poses=poses)
    assert bins.shape == (12,)
    for bad in (None, np.zeros((5, 3)), np.full((6, 3), np.nan)):
        with pytest.raises(ValueError, match="poses"):
            policy.act(frames, "Stop the red ball.", poses=bad)
