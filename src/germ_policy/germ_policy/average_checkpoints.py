"""`germ average OUT RUN RUN [...]`: one checkpoint whose weights are the mean of several.

Fine-tunes of one model (the same parent, different data order, objective
weights or length) end in the same basin but at different points; their
per-family success moves by ±10 points between runs.  Averaging their weights
("model soup", Wortsman et al. 2022; fairseq's checkpoint averaging) keeps
what they share and cancels part of what is noise.  It only makes sense for
runs of the same architecture started from the same weights: the configs must
match exactly, and the trainer's record of each input is kept in the output's
config (``averaged_from``).

Inputs are anything ``resolve_checkpoint`` accepts (a run folder, a training
checkpoint, an exported checkpoint).  Floating tensors are averaged in float64
and stored in their own dtype; integer buffers must be equal in every input.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from safetensors.torch import load_file

from .policies.germ.modeling_germ import (CONFIG_NAME, WEIGHTS_NAME, load_pretrained, resolve_checkpoint,
                                          save_pretrained)


def average_state_dicts(states: list[dict[str, torch.Tensor]], weights: list[float] | None = None
                        ) -> dict[str, torch.Tensor]:
    """Weighted mean of state dicts with the same keys and shapes (weights sum to 1)."""
    if len(states) < 2:
        raise ValueError("averaging needs at least two checkpoints")
    weights = [1.0 / len(states)] * len(states) if weights is None else weights
    if len(weights) != len(states) or any(w < 0 for w in weights) or abs(sum(weights) - 1.0) > 1e-6:
        raise ValueError(f"weights must be {len(states)} non-negative numbers summing to 1, got {weights}")
    keys = set(states[0])
    for i, s in enumerate(states[1:], 1):
        if set(s) != keys:
            raise ValueError(f"checkpoint {i} has other tensors than checkpoint 0: {sorted(keys ^ set(s))[:5]}")
    out = {}
    for k, t0 in states[0].items():
        if any(s[k].shape != t0.shape for s in states):
            raise ValueError(f"tensor {k} differs in shape between checkpoints")
        if t0.is_floating_point():
            out[k] = sum(w * s[k].double() for w, s in zip(weights, states)).to(t0.dtype)
        else:
            if any(not torch.equal(s[k], t0) for s in states):
                raise ValueError(f"integer tensor {k} differs between checkpoints: cannot average it")
            out[k] = t0.clone()
    return out


def average_checkpoints(sources: list[str | Path], out: str | Path, weights: list[float] | None = None) -> Path:
    dirs = [resolve_checkpoint(s) for s in sources]
    metas = [json.loads((d / CONFIG_NAME).read_text()) for d in dirs]
    for d, m in zip(dirs[1:], metas[1:]):
        if m["config"] != metas[0]["config"]:
            diff = sorted(k for k in set(m["config"]) | set(metas[0]["config"])
                          if m["config"].get(k) != metas[0]["config"].get(k))
            raise ValueError(f"{d} has another model config than {dirs[0]} (differs in {diff}): "
                             "only fine-tunes of one architecture can be averaged")
    avg = average_state_dicts([load_file(str(d / WEIGHTS_NAME)) for d in dirs], weights)
    model = load_pretrained(dirs[0])
    model.load_state_dict(avg)
    return save_pretrained(model, out, extra={"averaged_from": [str(d) for d in dirs],
                                              "average_weights": weights or [1.0 / len(dirs)] * len(dirs)})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="germ average", description=__doc__.split("\n")[0])
    p.add_argument("out", help="folder to write (config.json + model.safetensors)")
    p.add_argument("checkpoints", nargs="+", help="run folders or checkpoints of the same model")
    p.add_argument("--weights", type=float, nargs="+", help="one weight per checkpoint (default: equal)")
    a = p.parse_args(argv)
    try:
        path = average_checkpoints(a.checkpoints, a.out, a.weights)
    except (ValueError, FileNotFoundError) as e:
        p.error(str(e))
    print(f"wrote {path} (mean of {len(a.checkpoints)} checkpoints)")
    return 0
