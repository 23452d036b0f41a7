"""The NumPy decode path against GermModel.greedy_decode, the reference it replaces on CPU."""
from pathlib import Path

import numpy as np
import pytest
import torch

from _germ_testing import random_batch, small_config, trained_looking
from germ_policy.policies.germ.modeling_germ import GermModel, GermPolicy, load_pretrained
from germ_policy.policies.germ.numpy_decode import NumpyGreedyDecoder

CHECKPOINT = Path(__file__).resolve().parents[3] / "checkpoints" / "germ_tiny"


def _assert_same_decisions(model: GermModel, observations: int, d_model: int, tokens_per_image: int):
    """One decoder for all observations: its preallocated KV cache must not carry one
    decision's keys into the next."""
    decoder = NumpyGreedyDecoder(model)
    g = torch.Generator().manual_seed(0)
    for _ in range(observations):
        tokens = torch.randn(1, model.config.history, tokens_per_image, d_model, generator=g)
        ref_bins, ref_logits = model.greedy_decode(tokens)
        bins, logits = decoder.decode(*model.decode_prefix(tokens))
        np.testing.assert_array_equal(bins, ref_bins[0].numpy())
        np.testing.assert_allclose(logits, ref_logits[0].numpy(), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("model_name", ["germ", "rt1"])   # sparse MoE and dense FFN layers
def test_numpy_decoding_picks_the_bins_of_the_torch_decoder(model_name):
    torch.manual_seed(0)
    model = trained_looking(GermModel(small_config(model_name)).eval())
    _assert_same_decisions(model, 10, model.config.d_model, model.config.tokens_per_image)


def test_the_committed_checkpoint_decodes_the_same_both_ways():
    model = load_pretrained(CHECKPOINT).eval()
    _assert_same_decisions(model, 10, model.config.d_model, model.config.tokens_per_image)


def test_the_policy_decodes_in_numpy_on_cpu_with_the_same_commands():
    torch.manual_seed(0)
    model = trained_looking(GermModel(small_config("germ")).eval())
    fast, reference = GermPolicy(model), GermPolicy(model, numpy_decode=False)
    assert fast.numpy_decoder is not None and reference.numpy_decoder is None
    images, _, _ = random_batch(model.config, batch=3, frames=6)
    for frames in images.numpy():
        for instruction in ("Go to the red cube.", "Stop the ball quickly with a bounding gait."):
            bins, vec = fast.act(frames, instruction)
            ref_bins, ref_vec = reference.act(frames, instruction)
            np.testing.assert_array_equal(bins, ref_bins)
            np.testing.assert_array_equal(vec, ref_vec)
    # smoothing and beams are torch-only options: they keep the torch path
    assert GermPolicy(model, smooth_bins=2).numpy_decoder is None
    assert GermPolicy(model, beam_width=4).numpy_decoder is None


def test_models_numpy_does_not_cover_keep_the_torch_path():
    model = GermModel(small_config("germ", place_token=True)).eval()
    assert "place token" in NumpyGreedyDecoder.unsupported(model)
    with pytest.raises(ValueError, match="place token"):
        NumpyGreedyDecoder(model)
    assert GermPolicy(model).numpy_decoder is None


def test_a_prefix_of_the_wrong_shape_is_refused():
    model = GermModel(small_config("germ")).eval()
    decoder = NumpyGreedyDecoder(model)
    tokens = torch.randn(1, model.config.history, model.config.tokens_per_image, model.config.d_model)
    h, cache = model.decode_prefix(tokens)
    with pytest.raises(ValueError, match="layers"):
        decoder.decode(h, cache[:1])
    with pytest.raises(ValueError, match="prefix of"):
        decoder.decode(h, [(k[:, :-1], v[:, :-1]) for k, v in cache])
    with pytest.raises(ValueError, match="one observation"):
        model.decode_prefix(tokens.repeat(2, 1, 1, 1))


def test_the_steps_keep_numpy_blas_on_one_thread_and_restore_it(monkeypatch):
    from threadpoolctl import threadpool_info

    def blas_threads():
        return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]
    model = GermModel(small_config("germ")).eval()
    decoder = NumpyGreedyDecoder(model)
    layer = decoder.layers[0]
    seen, step = [], layer.step
    monkeypatch.setattr(layer, "step", lambda *a: (seen.append(blas_threads()), step(*a))[1])
    before = blas_threads()
    tokens = torch.randn(1, model.config.history, model.config.tokens_per_image, model.config.d_model)
    decoder.decode(*model.decode_prefix(tokens))
    assert len(seen) == model.config.action_dims - 1 and all(set(s) == {1} for s in seen)
    assert blas_threads() == before


def test_concurrent_decodes_do_not_share_a_kv_cache():
    """The KV buffers belong to the decoder: two threads deciding at once (a multi-threaded
    executor) must each get their own observation's bins."""
    import threading
    torch.manual_seed(0)
    model = trained_looking(GermModel(small_config("germ")).eval())
    decoder = NumpyGreedyDecoder(model)
    g = torch.Generator().manual_seed(3)
    prefixes = [model.decode_prefix(torch.randn(1, model.config.history, model.config.tokens_per_image,
                                                model.config.d_model, generator=g)) for _ in range(2)]
    expected = [decoder.decode(*p)[1] for p in prefixes]
    errors = []

    def worker(i):
        for _ in range(30):
            if not np.array_equal(decoder.decode(*prefixes[i])[1], expected[i]):
                errors.append(i)
    threads = [threading.Thread(target=worker, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []


def test_forced_bins_are_decoded_as_given_and_condition_only_the_later_dims():
    """``germ eval --expert-dims``: a forced dim holds its bin, the dims before it are decided as
    without it, and the dims after it are decided on it (both decode paths agree)."""
    torch.manual_seed(0)
    model = trained_looking(GermModel(small_config("germ")).eval())
    decoder = NumpyGreedyDecoder(model)
    tokens = torch.randn(1, model.config.history, model.config.tokens_per_image, model.config.d_model,
                         generator=torch.Generator().manual_seed(5))
    free_bins, free_logits = model.greedy_decode(tokens)
    j = 3
    bin_ = (int(free_bins[0, j]) + 100) % model.config.num_bins     # not the free choice
    bins, logits = model.greedy_decode(tokens, forced={j: bin_})
    np_bins, np_logits = decoder.decode(*model.decode_prefix(tokens), {j: bin_})
    np.testing.assert_array_equal(np_bins, bins[0].numpy())
    np.testing.assert_allclose(np_logits, logits[0].numpy(), rtol=1e-4, atol=1e-4)
    assert int(bins[0, j]) == bin_
    torch.testing.assert_close(logits[:, :j + 1], free_logits[:, :j + 1])   # dims <= j never see it
    assert not torch.allclose(logits[:, j + 1], free_logits[:, j + 1])     # dim j + 1 is decided on it
    # teacher-forced on the decoded bins, the model's own forward gives the same later logits
    ref, _ = model(tokens, bins)
    torch.testing.assert_close(logits, ref, rtol=1e-4, atol=1e-4)


def test_the_policy_forces_command_dims_and_refuses_bad_ones():
    from germ_policy import action_tokenizer
    from low_level_ctrl import command_space as cs
    torch.manual_seed(0)
    model = trained_looking(GermModel(small_config("germ")).eval())
    images, _, _ = random_batch(model.config, batch=1, frames=6)
    frames, text = images[0].numpy(), "Stop the ball quickly with a bounding gait."
    vy = cs.INDEX["vy"]
    for policy in (GermPolicy(model), GermPolicy(model, numpy_decode=False)):
        free, _ = policy.act(frames, text)
        forced = (int(free[vy]) + 60) % action_tokenizer.NUM_BINS
        bins, vec = policy.act(frames, text, forced={vy: forced})
        assert bins[vy] == forced and vec[vy] == pytest.approx(action_tokenizer.decode(bins)[vy])
        with pytest.raises(ValueError, match="not a valid bin"):
            policy.act(frames, text, forced={cs.INDEX["terminate"]: 7})   # terminate takes only its end bins
        with pytest.raises(ValueError, match="not one of"):
            policy.act(frames, text, forced={12: 0})
    with pytest.raises(ValueError, match="greedy decoding"):
        GermPolicy(model, beam_width=2).act(frames, text, forced={vy: 0})


def test_sample_bin_weighs_a_spread_of_bins_against_one_dense_bin():
    from germ_policy.policies.germ.numpy_decode import sample_bin
    K = 16
    q = np.full(K, 1e-3)
    q[2] = 0.6                # one bin the data always takes (the argmax)
    q[8:14] = 0.4             # a decision the data spreads over six bins
    logits = np.log(q / (1 - q))
    valid = np.ones(K, bool)
    valid[15] = False
    logits[15] = 50.0         # an invalid bin is never drawn, however high its logit
    rng = np.random.default_rng(0)
    draws = np.array([sample_bin(logits, valid, 1.0, True, rng) for _ in range(4000)])
    assert int(np.argmax(np.where(valid, logits, -np.inf))) == 2
    assert not (draws == 15).any()
    spread = np.isin(draws, range(8, 14)).mean()
    assert abs(spread - 2.4 / (0.6 + 2.4 + 9e-3)) < 0.03          # P proportional to Q at T = 1
    cold = np.array([sample_bin(logits, valid, 0.05, True, rng) for _ in range(500)])
    assert (cold == 2).mean() > 0.95                               # T -> 0 is the argmax
    # imitation logits are log-probabilities: softmax(logit / T)
    p = np.array([sample_bin(np.log([0.2, 0.8]), np.ones(2, bool), 1.0, False, rng) for _ in range(4000)])
    assert abs(p.mean() - 0.8) < 0.03
    for bad in (0.0, float("nan")):
        with pytest.raises(ValueError, match="temperature"):
            sample_bin(logits, valid, bad, True, rng)


def test_a_sampling_policy_draws_only_its_fields_reproducibly_in_both_paths():
    torch.manual_seed(0)
    model = trained_looking(GermModel(small_config("germ")).eval())
    greedy = GermPolicy(model)
    images, _, _ = random_batch(model.config, batch=4, frames=6)
    fields = ("vx", "wz")
    from low_level_ctrl.command_space import INDEX
    drawn = [INDEX[f] for f in fields]
    runs = []
    for numpy_decode in (True, False):
        policy = GermPolicy(model, numpy_decode=numpy_decode, sample_temperature=1.0, sample_fields=fields)
        assert (policy.numpy_decoder is not None) == numpy_decode
        policy.reseed(7)
        runs.append([policy.act(frames, "Go to the red cube.")[0] for frames in images.numpy()])
    differ = 0
    for frames, fast, ref in zip(images.numpy(), *runs):
        np.testing.assert_array_equal(fast, ref)           # the same draws from the same seed either way
        g = greedy.act(frames, "Go to the red cube.")[0]
        differ += int((fast[drawn] != g[drawn]).any())
        # the dims before the first drawn one in decode order are the greedy ones
        assert fast[INDEX["terminate"]] == g[INDEX["terminate"]]
    assert differ > 0                                       # a random-looking head's draws leave the argmax
    # fed the argmax, every dim but the drawn ones decodes as greedy does
    for numpy_decode in (True, False):
        policy = GermPolicy(model, numpy_decode=numpy_decode, sample_temperature=1.0, sample_fields=fields,
                            sample_feed_argmax=True)
        moved = 0
        for frames in images.numpy():
            got, g = policy.act(frames, "Go to the red cube.")[0], greedy.act(frames, "Go to the red cube.")[0]
            keep = [d for d in range(len(g)) if d not in drawn]
            np.testing.assert_array_equal(got[keep], g[keep])
            moved += int((got[drawn] != g[drawn]).any())
        assert moved > 0
    with pytest.raises(ValueError, match="unknown command fields"):
        GermPolicy(model, sample_temperature=1.0, sample_fields=("speed",))
    for bad in (dict(sample_temperature=1.0, beam_width=2), dict(sample_temperature=float("nan"))):
        with pytest.raises(ValueError, match="sample_temperature"):
            GermPolicy(model, **bad)
