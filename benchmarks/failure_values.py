"""Does the Q-head know a failed episode from a demonstration?  Its values by steps to the end.

    python benchmarks/failure_values.py --run checkpoints/germ_tiny [--run ...] \
        --data bags/v28/auto --data bags/v28/demo [--per-bucket 120]

Offline RL can only learn from the auto-collected failures (reward 0) if their zero reaches
back from the episode's end into the steps that led there.  A one-step TD target carries it
one action dim per target-network update (12 per control step; the target network follows
the online one at ``target_tau`` per step), so after a fine-tune of a few thousand steps it
may have reached only the last few control steps of a failure.  This teacher-forces each
sampled step with the data's own bins and reads:
  * value:     max of Q over the first decoded dim's bins, the head's estimate of the state's value;
  * data Q:    Q of the data's own bin, averaged over the 12 dims;
  * MC return: the episode's discounted return from that step (0 for every step of a failure);
per source (demonstrations; failures: sub-optimal episodes with reward 0) and bucket of steps
before the episode's end.  A head that has learnt from the failures scores their steps far
below the demonstrations' at the same distance from the end.  Last line: one JSON object.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from germ_policy.data.dataset import EpisodeDataset
from germ_policy.modules.text_encoder import TextEncoder
from germ_policy.policies.germ.modeling_germ import GermPolicy

BUCKETS = ((0, 5), (5, 25), (25, 75), (75, 10_000))   # steps before the episode's last one


def bucket_name(lo: int, hi: int) -> str:
    return f"{lo}-{hi - 1}" if hi < 10_000 else f"{lo}+"


def pick(ds: EpisodeDataset, per_bucket: int, seed: int) -> dict[tuple[str, int], np.ndarray]:
    """Sample indices per (source, bucket), the same for every run."""
    rng = np.random.default_rng(seed)
    steps = np.array([e.steps for e in ds.episodes])
    ep_of = np.repeat(np.arange(len(ds.episodes)), steps)            # no mirrored views here
    t = np.arange(len(ep_of)) - np.repeat(np.cumsum(steps) - steps, steps)
    to_end = steps[ep_of] - 1 - t
    demo = np.asarray(ds.is_demo_mask(), bool)
    reward = np.array([float(e.meta.get("reward", e.reward)) for e in ds.episodes])
    failed = ~demo & (reward[ep_of] <= 0)
    out = {}
    for source, mask in (("demo", demo), ("failure", failed)):
        for b, (lo, hi) in enumerate(BUCKETS):
            idx = np.flatnonzero(mask & (to_end >= lo) & (to_end < hi))
            if len(idx):
                out[(source, b)] = rng.choice(idx, size=min(per_bucket, len(idx)), replace=False)
    return out


def values(run: str, data: list[str], per_bucket: int, seed: int, text_encoder) -> dict:
    policy = GermPolicy.load(run, text_encoder=text_encoder)
    model = policy.model.eval()
    if not model.config.use_q_learning:
        raise SystemExit(f"{run}: an imitation model has no Q-values")
    ds = EpisodeDataset(data, history=policy.history, history_stride=policy.history_stride,
                        history_ticks=model.config.history_ticks, ego_motion=model.config.ego_motion)
    order = list(model.config.action_order)
    out = {}
    picked = pick(ds, per_bucket, seed)
    for (source, b), idx in tqdm(sorted(picked.items()), desc=f"values {Path(run).name}", leave=False):
        rows = []
        for i in idx:
            item = ds[int(i)]
            q = torch.sigmoid(policy.sample_logits(item))
            data_bins = item["actions"].long()[order]
            data_q = q.gather(-1, data_bins[:, None]).mean().item()
            rows.append((q[0].max().item(), data_q, item["mc_return"].item()))
        out[(source, b)] = np.array(rows)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run", action="append", required=True, help="run or checkpoint folder (repeatable)")
    p.add_argument("--data", action="append", required=True,
                   help="bag folder with failures and / or demonstrations, FOLDER[@families] (repeatable)")
    p.add_argument("--per-bucket", type=int, default=120, help="steps sampled per source and bucket")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    if a.per_bucket < 1:
        p.error("--per-bucket must be >= 1")
    torch.set_num_threads(a.threads)
    text = TextEncoder()
    fig = {}
    print(f"{'run':<22}{'source':<9}{'to end':>8}{'steps':>6}{'value':>8}{'data Q':>8}{'MC ret':>8}")
    for run in a.run:
        name = Path(run).name
        for (source, b), r in values(run, a.data, a.per_bucket, a.seed, text).items():
            m = r.mean(axis=0)
            bn = bucket_name(*BUCKETS[b])
            print(f"{name:<22}{source:<9}{bn:>8}{len(r):>6}{m[0]:>8.3f}{m[1]:>8.3f}{m[2]:>8.3f}")
            key = f"{name}_{source}_{bn.replace('-', '_').replace('+', 'plus')}"
            fig[f"{key}_value"] = round(float(m[0]), 4)
            fig[f"{key}_data_q"] = round(float(m[1]), 4)
    print(json.dumps(fig))


if __name__ == "__main__":
    main()
