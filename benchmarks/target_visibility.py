"""Can the head camera see the target at all? Share of it in view from the start, facing it.

    python benchmarks/target_visibility.py [--episodes 20] [--families go_avoid] [--obstacle-height 0.2]

For the evaluation's seeded scenes (seeds from 1 000 000, gaits trotting / bounding in turn,
as `germ eval --episodes N --gaits trotting bounding`), the robot is put at its start facing the
target and the head camera's segmentation render counts the target's pixels twice: in the full
scene, and with every other object removed. Their ratio is the share of the target that the
other objects leave visible. A target fully hidden at the start is one the policy cannot find
by looking: it has to act on what hides it. (go_avoid's obstacle is taller than the camera and
sits on the line to the target: the twenty-seventh session found every target hidden.)
Last line: one JSON object of the figures.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
from tqdm import tqdm

from quard_sim.tasks.scenes import SceneConfig, episode_scene
from quard_sim.tasks.visibility import visible_share
from quard_sim.tasks.vocabulary import FAMILIES

GAITS = ("trotting", "bounding")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=20, help="scenes per family")
    p.add_argument("--families", default=",".join(FAMILIES))
    p.add_argument("--seed", type=int, default=1_000_000)
    p.add_argument("--obstacle-height", type=float, default=SceneConfig.obstacle_height,
                   help="go_avoid's obstacle height, m (SceneConfig.obstacle_height)")
    a = p.parse_args()
    families = [f for f in a.families.split(",") if f]
    cfg = SceneConfig(obstacle_height=a.obstacle_height)
    t0 = time.perf_counter()
    shares: dict[str, list[float]] = {f: [] for f in families}
    jobs = [(f, i) for f in families for i in range(a.episodes)]
    for f, i in tqdm(jobs, desc="scenes", unit="scene"):
        scene = episode_scene(f, a.seed + i, gait=GAITS[i % len(GAITS)], cfg=cfg)
        share = visible_share(scene)
        if share is not None:   # a target too small to cover a pixel says nothing about occlusion
            shares[f].append(share)

    print(f"\nTarget visible from the start, facing it (share of its pixels the other objects leave),"
          f" {a.episodes} scenes per family, go_avoid obstacle {a.obstacle_height:.2f} m, "
          f"{time.perf_counter() - t0:.0f} s")
    print(f"{'family':<12} {'scenes':>6} {'median':>7} {'hidden %':>9} {'< half %':>9}")
    out: dict = {}
    for f in families:
        s = np.array(shares[f])
        if not len(s):
            continue
        print(f"{f:<12} {len(s):>6} {np.median(s):>7.2f} {100 * np.mean(s == 0):>9.0f} {100 * np.mean(s < 0.5):>9.0f}")
        out[f"{f}_visible_median_frac"] = round(float(np.median(s)), 3)
        out[f"{f}_hidden_pct"] = round(100 * float(np.mean(s == 0)), 1)
    out.update(obstacle_height_m=a.obstacle_height, scenes_per_family=a.episodes,
               wall_s=round(time.perf_counter() - t0, 1))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
