"""Can the tiny encoder tell where the *named* target is in one head frame?

    python benchmarks/grounding_probe.py [--scenes 400] [--size 128] [--steps 1500]

Renders single head-camera frames of seen go_to / distinguish / go_avoid scenes, each
scene from 6 random headings (a quarter with the named target out of view), and trains
the tiny preset's trainable part (last MBConv block + FiLM on the instruction +
TokenLearner, on the frozen ImageNet prefix) with one linear layer to name the target's
place: out of view / left / centre (|bearing| <= 10 deg) / right (data/grounding_labels.py,
the labels of ``germ train --grounding-weight``).  Test frames come
from other scenes.  This is the grounding a policy needs to end its search turn; the
closed-loop policies spin past targets that are in view (docs/results.md), and this
says whether the features could have told them.  ``--size 256`` upsamples the frames
before the encoder (an 8 x 8 instead of a 4 x 4 feature map).  Chance is ~28 %.

Last line: one JSON object of the figures.
"""
from __future__ import annotations

import argparse
import json
import math
import random
import time

import numpy as np
import torch
from tqdm import tqdm

from germ_policy.data.grounding_labels import HALF_VIEW_RAD, PLACES as CLASSES, place_classes


def render_frames(n_scenes: int, seed0: int, rng: random.Random):
    """(frames uint8 [N, H, W, 3], instructions, labels) from n_scenes scenes x 6 headings."""
    import mujoco

    from quard_sim.tasks.episode import Episode, EpisodeConfig
    from quard_sim.tasks.success import bearing
    ep = Episode(EpisodeConfig(split="seen"))
    frames, texts, labels = [], [], []
    for i in tqdm(range(n_scenes), desc=f"render scenes from seed {seed0}", unit="scene"):
        scene = ep.reset(family=("go_to", "distinguish", "go_avoid")[i % 3], seed=seed0 + i, split="seen")
        w, st = ep.world, ep.task_state()
        for _ in range(6):
            if rng.random() < 0.25:
                b = rng.choice((-1, 1)) * rng.uniform(math.radians(45), math.pi)
            else:
                b = rng.uniform(-HALF_VIEW_RAD + 0.01, HALF_VIEW_RAD - 0.01)
            yaw = st.yaw + bearing(st, scene.target.xy) - b   # turn the robot so the target is at b
            w.data.qpos[3:7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
            mujoco.mj_forward(w.model, w.data)
            labels.append(int(place_classes(b)))
            frames.append(w.render("head"))
            texts.append(scene.instruction)
    ep.close()
    return np.stack(frames), texts, torch.tensor(labels)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenes", type=int, default=400, help="training scenes (test: a quarter as many)")
    p.add_argument("--size", type=int, default=128, help="encoder input size (frames are 128 px)")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    from germ_policy.modules.text_encoder import TextEncoder
    from germ_policy.policies.germ.configuration_germ import GermConfig
    from germ_policy.policies.germ.modeling_germ import GermModel

    t0 = time.monotonic()
    rng = random.Random(0)
    train = render_frames(a.scenes, 0, rng)
    test = render_frames(max(a.scenes // 4, 10), 50_000, rng)
    render_s = time.monotonic() - t0
    texts = sorted(set(train[1]) | set(test[1]))
    emb = dict(zip(texts, TextEncoder().encode(texts)))
    cfg = GermConfig.from_preset("tiny", "rt1", image_size=(a.size, a.size), cache_frozen_features=False)
    model = GermModel(cfg).train()   # train(): the frozen prefix keeps its BatchNorm statistics
    head = torch.nn.Linear(cfg.tokens_per_image * cfg.d_model, len(CLASSES))

    def prepare(frames, instr, labels):
        frames = torch.from_numpy(frames)
        with torch.no_grad():
            feats = torch.cat([model.encoder.frozen_features(frames[i:i + 128]) for i in range(0, len(frames), 128)])
        return feats, torch.stack([emb[s] for s in instr]), labels

    (ftr, xtr, ytr), (fte, xte, yte) = prepare(*train), prepare(*test)

    def logits(f, x):
        return head(model.token_learner(model.encoder.forward_from_frozen(f, x)).flatten(1))

    def accuracy(f, x, y):
        with torch.no_grad():
            pred = torch.cat([logits(f[i:i + 256], x[i:i + 256]).argmax(1) for i in range(0, len(y), 256)])
        return (pred == y).float().mean().item(), pred

    params = [q for q in model.parameters() if q.requires_grad] + list(head.parameters())
    opt = torch.optim.Adam(params, lr=1e-3)
    g = torch.Generator().manual_seed(0)
    t1 = time.monotonic()
    for _ in tqdm(range(a.steps), desc="train probe", unit="step"):
        idx = torch.randint(0, len(ytr), (64,), generator=g)
        loss = torch.nn.functional.cross_entropy(logits(ftr[idx], xtr[idx]), ytr[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    train_s = time.monotonic() - t1
    acc_tr, _ = accuracy(ftr[:1000], xtr[:1000], ytr[:1000])
    acc_te, pred = accuracy(fte, xte, yte)
    chance = torch.bincount(yte, minlength=len(CLASSES)).max().item() / len(yte)

    print(f"\nnamed-target place from one frame, encoder input {a.size} px "
          f"({len(ytr)} training frames of {a.scenes} scenes, {len(yte)} test frames of other scenes)")
    corner = "true / predicted"
    print(f"{corner:<16}" + "".join(f"{c:>13}" for c in CLASSES))
    for i, c in enumerate(CLASSES):
        row = [int(((yte == i) & (pred == j)).sum()) for j in range(len(CLASSES))]
        print(f"{c:<16}" + "".join(f"{v:>13}" for v in row))
    print(f"\ntest accuracy {acc_te:.3f}  train accuracy {acc_tr:.3f}  majority class {chance:.3f}  "
          f"(render {render_s:.0f} s, probe training {train_s:.0f} s)")
    print(json.dumps({"input_px": a.size, "train_frames": len(ytr), "test_accuracy_frac": round(acc_te, 3),
                      "train_accuracy_frac": round(acc_tr, 3), "majority_frac": round(chance, 3),
                      "render_s": round(render_s, 1), "probe_train_s": round(train_s, 1)}))


if __name__ == "__main__":
    main()
