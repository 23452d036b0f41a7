"""Does a run's grounding follow the words?  Same frame, another object named.

    python benchmarks/grounding_swap.py --runs runs/v40/left runs/v41/swap [--scenes 80]

Renders head-camera frames of seen go_to / go_avoid / distinguish / go_through scenes (seeds
from --seed, never trained on), one per nameable object with the robot turned to face it (left out
where it shows fewer than 20 pixels: hidden behind go_avoid's obstacle, or far), and
asks each run's grounding head (``grounding_head.safetensors`` beside the run's checkpoint, or
its own place head) where the object is that the instruction names — every nameable object of
the scene in turn, in the episode's own words (``grounding_labels.named_others``).  The answer
is right when it is that object's place in the frame (out of view / left / centre / right).

Columns: *named, faced*: the instruction names the object in front of the robot (answer
"centre"); *look-alike*: it names another object, out of view, while the one in front shares its
colour (*same colour*), its shape (*same shape*), or neither; the figure there is how often the
head answers "centre" anyway, i.e. takes the object in front for the named one (lower is better).
The policies went to a same-colour or same-shape distractor in 8 of their 11 failed go_to
episodes (docs/results.md, forty-first session).
Last line: one JSON object of the figures.
"""
from __future__ import annotations

import argparse
import json
import math
import random
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from germ_policy.data.grounding_labels import named_others, place_classes
from germ_policy.train import load_place_head

FAMILIES = ("go_to", "go_avoid", "distinguish", "go_through")
CENTRE = 2
MIN_PIXELS = 20     # a faced object showing fewer head-camera pixels is left out


def relation(a: str, b: str) -> str:
    """How the labels of two objects relate: same colour / same shape / letter / other."""
    if a.startswith("letter") or b.startswith("letter"):
        return "letter"
    (ca, sa), (cb, sb) = a.split()[:2], b.split()[:2]
    return "same colour" if ca == cb else "same shape" if sa == sb else "other"


def render_queries(n_scenes: int, seed0: int, rng: random.Random):
    """Frames uint8 [N, H, W, 3] and queries [(frame index, instruction, true place, relation)]:
    relation "faced" when the named object is the one in front."""
    import mujoco

    from quard_sim.tasks.episode import Episode, EpisodeConfig
    from quard_sim.tasks.success import bearing
    ep = Episode(EpisodeConfig(split="seen"))
    frames, queries = [], []
    for i in tqdm(range(n_scenes), desc=f"render scenes from seed {seed0}", unit="scene"):
        family = FAMILIES[i % len(FAMILIES)]
        scene = ep.reset(family=family, seed=seed0 + i, split="seen")
        named = [(scene.instruction, scene.target)] + [
            (text, next(o for o in scene.objects if o.xy == xy and not o.is_target))
            for text, xy in named_others(family, seed0 + i, scene.instruction)]
        w, st = ep.world, ep.task_state()
        for _, faced in named:
            b = rng.uniform(-math.radians(8), math.radians(8))
            yaw = st.yaw + bearing(st, faced.xy) - b        # turn the robot so ``faced`` is at b
            w.data.qpos[3:7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
            mujoco.mj_forward(w.model, w.data)
            if w.head_pixels_of(faced.body) < MIN_PIXELS:   # hidden (go_avoid's obstacle) or too far to tell
                continue
            turned = ep.task_state()
            frames.append(w.render("head"))
            for text, o in named:
                place = int(place_classes(bearing(turned, o.xy)))
                rel = "faced" if o is faced else relation(faced.label, o.label)
                queries.append((len(frames) - 1, text, place, rel))
    ep.close()
    return np.stack(frames), queries


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", nargs="+", required=True, help="training runs (their grounding head is read)")
    p.add_argument("--scenes", type=int, default=80)
    p.add_argument("--seed", type=int, default=7_000_000)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    from germ_policy.modules.text_encoder import TextEncoder

    t0 = time.monotonic()
    frames, queries = render_queries(a.scenes, a.seed, random.Random(0))
    texts = sorted({q[1] for q in queries})
    emb = dict(zip(texts, TextEncoder().encode(texts)))
    kinds = ("faced", "same colour", "same shape", "other", "letter")
    figures, table = {}, []
    for run in a.runs:
        model, head = load_place_head(run)
        counts = defaultdict(lambda: [0, 0])          # kind -> [hits, queries]
        with torch.no_grad():
            for k in tqdm(range(0, len(queries), 64), desc=Path(run).name, unit="batch"):
                batch = queries[k:k + 64]
                f = torch.from_numpy(frames[[q[0] for q in batch]])[:, None]
                x = torch.stack([emb[q[1]] for q in batch])
                pred = head(model.frame_tokens(f, x)[:, 0].flatten(1)).argmax(-1).tolist()
                for (_, _, place, rel), y in zip(batch, pred):
                    counts["all"][0] += int(y == place)
                    counts["all"][1] += 1
                    if rel == "faced":
                        counts[rel][0] += int(y == CENTRE)
                        counts[rel][1] += 1
                    elif place == 0:                   # the named one out of view: "centre" is the look-alike
                        counts[rel][0] += int(y == CENTRE)
                        counts[rel][1] += 1
        frac = {k: (h / n if n else float("nan")) for k, (h, n) in counts.items()}
        table.append((Path(run).name, frac, counts))
        key = Path(run).name
        figures[f"{key}_accuracy_frac"] = round(frac["all"], 3)
        figures[f"{key}_named_faced_frac"] = round(frac.get("faced", float("nan")), 3)
        for kind in kinds[1:]:
            if kind in frac:
                figures[f"{key}_{kind.replace(' ', '_')}_taken_frac"] = round(frac[kind], 3)

    print(f"\n{len(frames)} frames of {a.scenes} seen scenes (seeds {a.seed}+), {len(queries)} queries, "
          f"{time.monotonic() - t0:.0f} s")
    print("named, faced: says centre (higher is better); look-alike columns: says centre for an object out of "
          "view (lower is better)\n")
    head_row = f"{'run':<18}{'all right':>10}{'named, faced':>14}" + "".join(f"{k:>13}" for k in kinds[1:])
    print(head_row)
    for name, frac, counts in table:
        cells = "".join(f"{frac[k]:>8.2f} ({counts[k][1]:>3})" if counts[k][1] else f"{'-':>13}" for k in kinds[1:])
        print(f"{name:<18}{frac['all']:>10.2f}{frac['faced']:>8.2f} ({counts['faced'][1]:>3})" + cells)
    print(json.dumps({"frames": len(frames), "queries": len(queries), **figures}))


if __name__ == "__main__":
    main()
