"""What a model's action head scores on the held-out steps where the expert turns or steps aside.

    python benchmarks/turn_values.py --run runs/v29/ballground [--run ...] --data bags/v28/heldout_stop

Where ``expert_bin_match.py`` counts how often the greedy bin turns the expert's way, this asks
why not: teacher-forced with the expert's earlier dims, the head's score of every wz (or vy) bin
- Q = sigmoid(logit) for the Q models, the softmax probability for imitation - on the demo steps
where the expert turns right, turns left (|wz| > 0.2 rad/s) or steps sideways (|vy| > 0.2 m/s).
Per case: the score of the expert's own bin, of the best bin on the expert's side, of the best
bin going straight (|value| <= 0.2) and on the other side, and how often the expert's side
beats both (what greedy decoding needs).  It also prints how the data spreads each case over
bins (distinct bins, the most frequent one's share): an action spread over many bins is the data
bin of few samples each.  Last line: one JSON object of the figures.
"""
from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from low_level_ctrl import command_space as cs
from germ_policy import action_tokenizer
from germ_policy.data.dataset import EpisodeDataset
from germ_policy.modules.text_encoder import TextEncoder
from germ_policy.policies.germ.modeling_germ import GermPolicy

MOVING = 0.2    # rad/s or m/s: expert steps that count as turning / stepping sideways
CASES = (("turn_right", "wz", -1), ("turn_left", "wz", +1), ("sidestep", "vy", 0))   # 0: either side


def bin_values(dim: int) -> np.ndarray:
    """The command value of each of the dim's bins."""
    bins = np.full((action_tokenizer.NUM_BINS, cs.DIM), action_tokenizer.NUM_BINS // 2, np.int64)
    bins[:, dim] = np.arange(action_tokenizer.NUM_BINS)
    return action_tokenizer.decode(bins)[:, dim]


def case_of(expert: np.ndarray) -> list[tuple[str, int, int]]:
    """(case, dim, side) of one expert command: side -1 / +1 is the sign of its value."""
    out = []
    for case, field, sign in CASES:
        d = cs.INDEX[field]
        v = expert[d]
        if abs(v) > MOVING and (sign == 0 or np.sign(v) == sign):
            out.append((case, d, int(np.sign(v))))
    return out


def scores(run: str, data: list[str], text_encoder) -> tuple[dict, dict]:
    policy = GermPolicy.load(run, text_encoder=text_encoder)
    model = policy.model.eval()
    ds = EpisodeDataset(data, history=policy.history, history_stride=policy.history_stride,
                        history_ticks=model.config.history_ticks, ego_motion=model.config.ego_motion)
    order = list(model.config.action_order)
    values = {cs.INDEX[f]: bin_values(cs.INDEX[f]) for f in ("wz", "vy")}
    rows = {case: [] for case, _, _ in CASES}
    spread = {case: Counter() for case, _, _ in CASES}
    for i in tqdm(np.flatnonzero(np.asarray(ds.is_demo_mask(), bool)), desc=f"scores {Path(run).name}", leave=False):
        item = ds[int(i)]
        bins = item["actions"].numpy()
        cases = case_of(action_tokenizer.decode(bins))
        if not cases:
            continue
        logits = policy.sample_logits(item)
        for case, d, side in cases:
            lg = logits[order.index(d)]
            s = (torch.sigmoid(lg) if model.config.use_q_learning else torch.softmax(lg, -1)).numpy()
            v = values[d]
            own, other = (v * side > MOVING), (v * side < -MOVING)
            straight = np.abs(v) <= MOVING
            rows[case].append((s[bins[d]], s[own].max(), s[straight].max(), s[other].max()))
            spread[case][int(bins[d])] += 1
    return {c: np.array(r).reshape(-1, 4) for c, r in rows.items()}, spread


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run", action="append", required=True, help="run or checkpoint folder (repeatable)")
    p.add_argument("--data", action="append", required=True, help="held-out bag folder (repeatable)")
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    text = TextEncoder()
    fig, spread = {}, None
    print(f"{'run':<28}{'case':<12}{'steps':>6}{'expert bin':>11}{'best own':>10}{'straight':>10}"
          f"{'other':>8}{'own wins':>10}")
    for run in a.run:
        rows, spread = scores(run, a.data, text)
        name = Path(run).name
        for case, r in rows.items():
            if not len(r):
                continue
            wins = float(np.mean((r[:, 1] > r[:, 2]) & (r[:, 1] > r[:, 3])))
            m = r.mean(axis=0)
            print(f"{name:<28}{case:<12}{len(r):>6}{m[0]:>11.3f}{m[1]:>10.3f}{m[2]:>10.3f}{m[3]:>8.3f}{wins:>10.2f}")
            fig.update({f"{name}_{case}_expert_bin_score": round(float(m[0]), 4),
                        f"{name}_{case}_best_own_score": round(float(m[1]), 4),
                        f"{name}_{case}_best_straight_score": round(float(m[2]), 4),
                        f"{name}_{case}_own_wins_frac": round(wins, 4)})
    print("\nhow the data spreads each case over bins")
    for case, c in spread.items():
        n = sum(c.values())
        if n:
            top = c.most_common(1)[0]
            print(f"  {case:<12} {n:>5} steps over {len(c):>3} bins; the most frequent, bin {top[0]}, {top[1] / n:.0%}")
            fig[f"data_{case}_distinct_bins"] = len(c)
            fig[f"data_{case}_top_bin_frac"] = round(top[1] / n, 4)
    print(json.dumps(fig))


if __name__ == "__main__":
    main()
