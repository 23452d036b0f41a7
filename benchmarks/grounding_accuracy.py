"""How well does a run trained with ``--grounding-weight`` place the named target on held-out episodes?

    python benchmarks/grounding_accuracy.py --run runs/v8/rt1_ground [--data bags/germ_v3/heldout]

Runs the trained model's encoder (FiLM on the instruction, TokenLearner) and the run's
grounding head (``grounding_head.safetensors`` beside its latest checkpoint, or the model's
own place head when it was trained with ``--set place_token=true``) on every step
frame of the episodes under ``--data`` and compares the predicted place (out of view / left /
centre / right) with the label from the regenerated scene and /odom
(data/grounding_labels.py).  Prints the accuracy per family and the confusion table; the
majority class is the baseline a head that ignores the image would reach.
Last line: one JSON object of the figures.
"""
from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict
from pathlib import Path

import torch
from tqdm import tqdm

from germ_policy.data.dataset import EpisodeDataset
from germ_policy.data.grounding_labels import PLACES, UNKNOWN
from germ_policy.modules.text_encoder import TextEncoder
from germ_policy.train import load_place_head


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run", required=True, help="training run trained with --grounding-weight")
    p.add_argument("--data", action="append", default=None, help="bag folder (default bags/germ_v3/heldout)")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    model, head = load_place_head(a.run)
    h = model.config.image_size[0]
    ds = EpisodeDataset(a.data or ["bags/germ_v3/heldout"], history=1, target_places=True, image_size=h)
    text = TextEncoder()
    counts = defaultdict(lambda: [0, 0])      # family -> [right, labelled]
    confusion = torch.zeros(len(PLACES), len(PLACES), dtype=torch.long)
    t0 = time.monotonic()
    with torch.no_grad():
        for ep, entry in enumerate(tqdm(ds.episodes, desc="episodes", unit="episode")):
            labels = torch.from_numpy(ds.episode_places(ep))
            if not bool((labels != UNKNOWN).any()):
                continue
            frames = torch.from_numpy(ds.episode_frames(ep))[:, None]       # [T, 1, H, W, 3]
            emb = text.encode([entry.meta["instruction"]]).expand(len(frames), -1)
            tokens = model.frame_tokens(frames, emb)[:, 0]                 # [T, S, d]
            pred = head(tokens.flatten(1)).argmax(-1)
            known = labels != UNKNOWN
            fam = entry.meta["family"]
            counts[fam][0] += int((pred[known] == labels[known]).sum())
            counts[fam][1] += int(known.sum())
            for t, q in zip(labels[known].tolist(), pred[known].tolist()):
                confusion[t, q] += 1
    total = sum(c[1] for c in counts.values())
    acc = sum(c[0] for c in counts.values()) / max(total, 1)
    majority = confusion.sum(1).max().item() / max(total, 1)
    print(f"\n{a.run}: named-target place on {total} labelled frames of {len(ds.episodes)} episodes "
          f"({time.monotonic() - t0:.0f} s)")
    print(f"{'family':<14}{'frames':>8}{'accuracy':>10}")
    for fam, (right, n) in sorted(counts.items()):
        print(f"{fam:<14}{n:>8}{right / n:>10.3f}")
    print(f"{'all':<14}{total:>8}{acc:>10.3f}   (majority class {majority:.3f})\n")
    corner = "true / predicted"
    print(f"{corner:<16}" + "".join(f"{c:>13}" for c in PLACES))
    for i, c in enumerate(PLACES):
        print(f"{c:<16}" + "".join(f"{int(v):>13}" for v in confusion[i]))
    print(json.dumps({"run": Path(a.run).name, "frames": total, "accuracy_frac": round(acc, 3),
                      "majority_frac": round(majority, 3),
                      **{f"{fam}_accuracy_frac": round(r / n, 3) for fam, (r, n) in sorted(counts.items())}}))


if __name__ == "__main__":
    main()
