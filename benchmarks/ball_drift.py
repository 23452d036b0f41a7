"""How far the stop ball drifts across the head camera's image while the side to step to is decided.

    python benchmarks/ball_drift.py --eval runs/v48/shadow_1m --eval runs/v48/shadow_2m [--after 0.6 1.2 2.4]

For each stop episode of a `germ eval --shadow` run, take the tick the expert began to intercept
(it has just found the ball) and ask what a robot standing there, facing the ball, would see
over the next seconds: the ball's horizontal place in the 128-px image (pinhole, the head
camera's 75 deg field of view) from its free roll (``Scene.ball_roll``), seen from the robot's
start (the search before the onset turns on the spot; the eval does not store the pose).
The drift is what tells the side the ball will pass on; the expert's first 2.4 s of sidestepping,
lent to the policy, make most of stop's successes (docs/results.md, forty-ninth session).
Last line: one JSON object of the figures.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from germ_policy import shadow
from quard_sim.robot_model import ModelConfig
from quard_sim.tasks.scenes import make_scene

IMAGE_PX = 128


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eval", action="append", required=True, help="a `germ eval --shadow` output folder (repeatable)")
    ap.add_argument("--after", type=float, nargs="+", default=[0.6, 1.2, 2.4], help="seconds after the onset")
    a = ap.parse_args()
    focal = (IMAGE_PX / 2) / math.tan(math.radians(ModelConfig().head_cam_fovy_deg / 2))
    results = json.loads(Path(a.eval[0], "results.json").read_text())["results"]
    split = results[0].get("split", "seen") if results else "seen"
    rows = []
    for d in a.eval:
        for f in sorted(Path(d, "shadow").glob("*_stop_*.csv")):
            times, phases, _, _ = shadow.read_csv(f)
            if "intercept" not in phases:
                continue
            t0 = times[phases.index("intercept")]
            scene = make_scene("stop", int(f.stem.rsplit("_", 1)[1]), split=split)
            x, y, _ = scene.robot_start
            ball = scene.ball_roll(np.array([t0, *(t0 + s for s in a.after)]))
            rel = ball - np.array([x, y])
            bearing = np.arctan2(rel[:, 1], rel[:, 0])
            ahead = bearing - bearing[0]                       # facing the ball at the onset
            px = focal * np.tan(ahead[1:])
            dist = float(np.hypot(*rel[0]))
            rows.append((dist, 2 * scene.cfg.ball_radius / dist * focal, np.abs(px)))
    if not rows:
        raise SystemExit("no stop episode with an interception under the given folders")
    dist = np.array([r[0] for r in rows])
    size = np.array([r[1] for r in rows])
    drift = np.array([r[2] for r in rows])
    print(f"{len(rows)} stop episodes: at the onset the ball is {np.median(dist):.2f} m away (median), "
          f"{np.median(size):.1f} px wide")
    print(f"{'after (s)':>10} | {'drift median (px)':>17} | {'10th pct':>8} | {'under 4 px':>10}")
    for i, s in enumerate(a.after):
        col = drift[:, i]
        print(f"{s:>10.1f} | {np.median(col):>17.1f} | {np.percentile(col, 10):>8.1f} | {100 * np.mean(col < 4):>9.0f}%")
    out = {"episodes": len(rows), "onset_distance_m": round(float(np.median(dist)), 2),
           "ball_width_px": round(float(np.median(size)), 1)}
    for i, s in enumerate(a.after):
        out[f"drift_{s:g}s_px".replace(".", "_")] = round(float(np.median(drift[:, i])), 1)
        out[f"under_4px_{s:g}s_pct".replace(".", "_")] = round(100 * float(np.mean(drift[:, i] < 4)), 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
