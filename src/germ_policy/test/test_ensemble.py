"""Several checkpoints deciding as one (policies/germ/ensemble.py)."""
import numpy as np
import pytest
import torch

from _germ_testing import random_batch, small_config, trained_looking
from germ_policy.policies.germ.ensemble import EnsemblePolicy
from germ_policy.policies.germ.modeling_germ import GermModel, GermPolicy

INSTRUCTION = "Go to the red cube."


def _model(name: str, seed: int) -> GermModel:
    torch.manual_seed(seed)
    return trained_looking(GermModel(small_config(name)).eval(), seed=seed + 1)


def _observations(cfg, n=4):
    images, _, _ = random_batch(cfg, batch=n, frames=cfg.history)
    return images.numpy()


@pytest.fixture(scope="module")
def text_encoder():
    from germ_policy.modules.text_encoder import TextEncoder
    return TextEncoder()


def _reference(members: list[GermPolicy], frames, q_values: bool) -> np.ndarray:
    """Dim by dim with the teacher-forced forward: every member reads the bins chosen so far,
    the mean of their values (sigmoid / softmax) picks the next bin -> bins in decode order."""
    model0 = members[0].model
    D = model0.config.action_dims
    tokens = [m.tokens(frames, INSTRUCTION) for m in members]
    actions = torch.zeros(1, D, dtype=torch.int64)
    with torch.no_grad():
        for i in range(D):
            logits = [m.model(t, actions)[0][0, i] for m, t in zip(members, tokens)]
            values = [torch.sigmoid(lg) if q_values else torch.softmax(lg, -1) for lg in logits]
            mean = torch.stack(values).mean(0).masked_fill(~model0.valid_bins[i], -1.0)
            actions[0, i] = int(mean.argmax())
    return actions[0].numpy()


def test_one_member_decides_as_that_policy(text_encoder):
    policy = GermPolicy(_model("germ", 0), text_encoder)
    alone = GermPolicy(_model("germ", 0), text_encoder)
    ensemble = EnsemblePolicy([policy])
    for frames in _observations(policy.model.config):
        bins, vec = ensemble.act(frames, INSTRUCTION)
        ref_bins, ref_vec = alone.act(frames, INSTRUCTION)
        np.testing.assert_array_equal(bins, ref_bins)
        np.testing.assert_array_equal(vec, ref_vec)


@pytest.mark.parametrize("name", ["germ", "rt1"])   # Q-values averaged / probabilities averaged
def test_members_values_are_averaged_dim_by_dim(text_encoder, name):
    members = [GermPolicy(_model(name, s), text_encoder) for s in (0, 10, 20)]
    ensemble = EnsemblePolicy(members)
    order = list(members[0].model.config.action_order)
    differs_from_first = 0
    for frames in _observations(members[0].model.config, n=6):
        bins, _ = ensemble.act(frames, INSTRUCTION)
        expected = _reference(members, frames, q_values=(name == "germ"))
        np.testing.assert_array_equal(bins[order], expected)   # ensemble bins are in command order
        differs_from_first += int((bins != members[0].act(frames, INSTRUCTION)[0]).any())
    assert differs_from_first > 0, "the ensemble must not just follow its first member"


def test_members_must_decide_alike(text_encoder):
    germ, rt1 = GermPolicy(_model("germ", 0), text_encoder), GermPolicy(_model("rt1", 0), text_encoder)
    with pytest.raises(ValueError, match="objective"):
        EnsemblePolicy([germ, rt1])
    with pytest.raises(ValueError, match="NumPy"):
        EnsemblePolicy([germ, GermPolicy(_model("germ", 1), text_encoder, numpy_decode=False)])
    with pytest.raises(ValueError, match="at least one"):
        EnsemblePolicy([])
    ego = GermPolicy(GermModel(small_config("germ", ego_motion=True)).eval(), text_encoder)
    with pytest.raises(ValueError, match="ego_motion"):   # its act needs poses the ensemble does not pass
        EnsemblePolicy([germ, ego])
