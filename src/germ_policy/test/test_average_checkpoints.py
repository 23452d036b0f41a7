"""Checkpoint averaging: the mean of the inputs' weights, refused where it would be meaningless."""
from __future__ import annotations

import json

import pytest
import torch
from _germ_testing import small_config

from germ_policy.average_checkpoints import average_checkpoints, average_state_dicts, main
from germ_policy.policies.germ.modeling_germ import GermModel, load_pretrained, save_pretrained


def _fine_tunes(tmp_path, n=2):
    """n copies of one small model, each moved differently (as fine-tunes from one parent)."""
    torch.manual_seed(0)
    parent = GermModel(small_config())
    dirs = []
    for i in range(n):
        child = GermModel(small_config())
        child.load_state_dict(parent.state_dict())
        with torch.no_grad():
            for p in child.parameters():
                p.add_(torch.randn_like(p), alpha=0.1 * (i + 1))
        dirs.append(save_pretrained(child, tmp_path / f"ft{i}" / "checkpoints" / "step_0000010" / "model"))
    return dirs


def test_average_is_the_mean_of_every_weight(tmp_path):
    a, b = _fine_tunes(tmp_path)
    out = average_checkpoints([a, b], tmp_path / "soup")
    avg, sa, sb = (load_pretrained(d).state_dict() for d in (out, a, b))
    for k, t in avg.items():
        if t.is_floating_point():
            torch.testing.assert_close(t, (sa[k] + sb[k]) / 2, rtol=0, atol=1e-6)
    # the averaged model differs from both inputs and records where it came from
    name = next(k for k, t in avg.items() if t.is_floating_point() and t.numel() > 10)
    assert not torch.equal(avg[name], sa[name]) and not torch.equal(avg[name], sb[name])
    meta = json.loads((out / "config.json").read_text())
    assert meta["averaged_from"] == [str(a), str(b)] and meta["average_weights"] == [0.5, 0.5]


def test_weights_and_run_folders(tmp_path):
    a, b = _fine_tunes(tmp_path)
    run_b = b.parents[2]  # a training run folder resolves through latest.json
    (run_b / "latest.json").write_text(json.dumps({"checkpoint": "checkpoints/step_0000010", "step": 10}))
    assert main([str(tmp_path / "soup"), str(a), str(run_b), "--weights", "0.25", "0.75"]) == 0
    avg, sa, sb = (load_pretrained(d).state_dict() for d in (tmp_path / "soup", a, b))
    k = "head.weight" if "head.weight" in avg else next(k for k, t in avg.items() if t.is_floating_point())
    torch.testing.assert_close(avg[k], 0.25 * sa[k] + 0.75 * sb[k], rtol=0, atol=1e-6)


def test_refuses_what_cannot_be_averaged(tmp_path):
    a, b = _fine_tunes(tmp_path)
    other = save_pretrained(GermModel(small_config(num_layers=1)), tmp_path / "other")
    with pytest.raises(ValueError, match="another model config.*num_layers"):
        average_checkpoints([a, other], tmp_path / "soup")
    with pytest.raises(ValueError, match="at least two"):
        average_checkpoints([a], tmp_path / "soup")
    with pytest.raises(ValueError, match="summing to 1"):
        average_checkpoints([a, b], tmp_path / "soup", weights=[0.5, 0.6])
    s = {"w": torch.ones(2), "n": torch.tensor(3)}
    with pytest.raises(ValueError, match="integer tensor n"):
        average_state_dicts([s, {"w": torch.ones(2), "n": torch.tensor(4)}])
    assert not (tmp_path / "soup").exists()  # nothing half-written
    with pytest.raises(SystemExit):  # the command line gives an argparse error, not a traceback
        main([str(tmp_path / "soup"), str(a), str(tmp_path / "missing")])
