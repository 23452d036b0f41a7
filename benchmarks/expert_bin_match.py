"""Train tiny `germ` and `rt1` on a small expert dataset; report how often their greedy bins
match the expert's on held-out episodes, per dimension (within +-2 bins), how often they
terminate where the expert went on, and how often they turn the expert's way.

    python benchmarks/expert_bin_match.py [--steps 400] [--batch-size 16] [--out runs/bin_match]
    python benchmarks/expert_bin_match.py --eval-only            # re-evaluate finished runs

Data: the synthetic toy task (germ_policy.synthetic_dataset; 60 % expert demos,
40 % perturbed failures) - training episodes from seed 0, held-out episodes from
seed 1000 (new scenes and instruction combinations; only their expert demos are
scored).  Or real bags: --data bags/DATASET --heldout bags/HELDOUT (scores their
demo episodes).
Last line: one JSON object of the figures.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from low_level_ctrl import command_space as cs
from germ_policy import action_tokenizer
from germ_policy.modules.text_encoder import TextEncoder
from germ_policy.policies.germ.modeling_germ import GermPolicy, resolve_checkpoint
from germ_policy.train import TrainConfig, train

TURNING = 0.2   # rad/s: expert steps that count as turning


def heldout_dataset(a, policy: GermPolicy):
    """The held-out samples as this policy reads them (its history length and spacing)."""
    if a.heldout:
        from germ_policy.data.dataset import EpisodeDataset
        return EpisodeDataset(a.heldout, history=policy.history, history_stride=policy.history_stride,
                              history_ticks=policy.model.config.history_ticks, ego_motion=policy.ego_motion)
    from germ_policy.synthetic_dataset import SyntheticEpisodeDataset
    return SyntheticEpisodeDataset(a.heldout_episodes, seed=1000, image_size=(128, 128), history=policy.history,
                                   history_stride=policy.history_stride,
                                   history_ticks=policy.model.config.history_ticks)


def evaluate(run: Path, a, text_encoder) -> dict:
    """On the held-out demo steps: per dim, the fraction whose greedy bin is within +-2 of the
    expert's (``match``); how often terminate fires on a step where the expert did not (one
    such step ends a closed-loop episode, so this rate compounds over ~100 decisions); where
    the expert turns (|wz| > TURNING), how often the model turns the same way, over all such
    steps and split into the expert's left and right turns (0.5 = a coin flip: the direction
    has not been learnt from the images; the search always turns left, so "left" is easy);
    and where the expert steps sideways (|vy| > TURNING m/s, stop's interceptions), how
    often the model steps the same way."""
    policy = GermPolicy.load(run, text_encoder=text_encoder)
    ds = heldout_dataset(a, policy)
    demo = np.asarray(ds.is_demo_mask(), bool)
    hits, n, false_term, n_cont = np.zeros(cs.DIM), 0, 0, 0
    same = {k: [0, 0] for k in ("turn", "turn_left", "turn_right", "sidestep")}   # [agree, steps]
    T, W, VY = cs.INDEX["terminate"], cs.INDEX["wz"], cs.INDEX["vy"]
    for i in tqdm(np.flatnonzero(demo), desc=f"eval {run.name}", leave=False):
        item = ds[int(i)]
        poses = item["poses"][:policy.history].numpy() if "poses" in item else None
        bins, vec = policy.act(item["images"][:policy.history].numpy(), item["instruction"], poses=poses)
        expert = item["actions"].numpy()
        hits += np.abs(bins - expert) <= 2
        n += 1
        if expert[T] < 128:
            n_cont += 1
            false_term += int(vec[T] >= 0.5)
        ex = action_tokenizer.decode(expert)
        for key, d in (("turn", W), ("turn_left" if ex[W] > 0 else "turn_right", W), ("sidestep", VY)):
            if abs(ex[d]) > TURNING:
                same[key][0] += int(np.sign(vec[d]) == np.sign(ex[d]))
                same[key][1] += 1
    return {"match": hits / max(n, 1), "false_terminate": false_term / max(n_cont, 1), "steps": n,
            **{f"same_{k}": agree / steps if steps else float("nan") for k, (agree, steps) in same.items()}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--models", nargs="+", default=["germ", "rt1"])
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--episodes", type=int, default=40, help="synthetic training episodes")
    p.add_argument("--heldout-episodes", type=int, default=12)
    p.add_argument("--data", action="append", default=[])
    p.add_argument("--heldout", action="append", default=[])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default="runs/bin_match")
    p.add_argument("--eval-only", action="store_true")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    for m in a.models:
        run = Path(a.out) / m
        if not a.eval_only:
            cfg = TrainConfig(data=a.data, synthetic_episodes=0 if a.data else a.episodes, model=m, preset="tiny",
                              out=str(run), steps=a.steps, batch_size=a.batch_size, warmup_steps=30,
                              lr=1e-3, save_every=100, threads=a.threads,
                              resume=(run / "latest.json").exists())
            train(cfg)
    text = TextEncoder()
    results = {m: evaluate(Path(a.out) / m, a, text) for m in a.models}
    scores = {m: r["match"] for m, r in results.items()}
    print(f"\nheld-out expert steps: {results[a.models[0]]['steps']}; greedy bin within +-2 of the expert's")
    print(f"{'dim':<12}" + "".join(f"{m:>12}" for m in a.models))
    for d, name in enumerate(cs.FIELDS):
        print(f"{name:<12}" + "".join(f"{scores[m][d]:>12.3f}" for m in a.models))
    print(f"{'mean':<12}" + "".join(f"{scores[m].mean():>12.3f}" for m in a.models))
    notes = {"false_terminate": "terminate on steps where the expert continued",
             "same_turn": f"turns the expert's way where it turns, |wz| > {TURNING} rad/s",
             "same_turn_left": "... where the expert turns left (the search's way)",
             "same_turn_right": "... where the expert turns right",
             "same_sidestep": f"steps the expert's way where it steps sideways, |vy| > {TURNING} m/s"}
    for key, note in notes.items():
        print(f"{key.replace('same_', 'same ').replace('_', ' '):<16}"
              + "".join(f"{results[m][key]:>8.3f}" for m in a.models) + f"   ({note})")
    fig = {f"{m}_match_{name}_frac": round(float(scores[m][d]), 4) for m in a.models for d, name in enumerate(cs.FIELDS)}
    fig.update({f"{m}_match_mean_frac": round(float(scores[m].mean()), 4) for m in a.models})
    fig.update({f"{m}_{key}_frac": None if np.isnan(results[m][key]) else round(results[m][key], 4)
                for m in a.models for key in notes})   # None: no such expert step held out
    for m in a.models:  # what was evaluated, also with --eval-only
        meta = json.loads((resolve_checkpoint(Path(a.out) / m) / "config.json").read_text())
        fig[f"{m}_train_steps"] = int(meta.get("step", 0))
    print(json.dumps(fig))


if __name__ == "__main__":
    main()
