"""Does the ROS graph move the robot as the in-process loop does on the same commands?

The policy is trained and evaluated in-process (RobotLoop); users run it through
sim_node + locomotion_node.  This replays one command script (turn on the spot,
walk, walking turn, strafe; 4 s of trot, or bound with ``--gait bound``) in ``--episodes`` episodes through the
graph in real time and in-process from the same start, and prints per episode
the yaw turned and the distance moved, and how far the graph's end pose is
from the in-process one.  Until the twentieth session the graph turned at
20-100 % of the in-process rate (docs/locomotion.md, "Control on fresh state").

    ./germ setup && source tools/env.sh && python benchmarks/graph_tracking.py [--episodes 6] [--gait bound]

The last printed line is one JSON object of the figures.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from low_level_ctrl import command_space as cs  # noqa: E402

SCRIPT = [(1.0, {"wz": 0.9}), (1.0, {"vx": 0.5}), (1.0, {"vx": 0.4, "wz": 0.5}), (1.0, {"vy": 0.3})]
GAIT_FIELDS = {"trot": {}, "bound": dict(zip(("theta1", "theta2", "theta3"), cs.GAITS["bound"]))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--gait", choices=sorted(GAIT_FIELDS), default="trot")
    ap.add_argument("--log-dir", default="/tmp/germ_graph_tracking")
    args = ap.parse_args()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(100, 199)))
    import rclpy
    from tqdm import tqdm

    from germ_policy.launcher import Graph, NodeSpec
    from graph_replay import GraphReplay, in_process_track

    script = [(sec, {**GAIT_FIELDS[args.gait], **fields}) for sec, fields in SCRIPT]
    seeds = [21 + i for i in range(args.episodes)]
    nodes = [NodeSpec("quard_sim", "sim_node", {"rtf": 1.0}, "sim"),
             NodeSpec("low_level_ctrl", "locomotion_node", {"use_sim_time": True}, "locomotion")]
    rclpy.init()
    with Graph(nodes, log_dir=Path(args.log_dir)) as graph:
        replay = GraphReplay(rclpy, graph, timeout=60)
        graph_tracks = [replay.track(script, s) for s in tqdm(seeds, desc="graph episodes", unit="ep")]
        replay.close()
    rclpy.try_shutdown()
    ref_tracks = [in_process_track(script, s) for s in seeds]

    print(f"gait: {args.gait}")
    print(f"{'seed':>5} {'yaw graph':>10} {'yaw in-proc':>12} {'ratio':>6} {'moved graph':>12} "
          f"{'moved in-proc':>14} {'end apart m':>12}")
    ratios, apart, dist = [], [], []
    for s, g, r in zip(seeds, graph_tracks, ref_tracks):
        ratios.append(g.yaw / r.yaw)
        apart.append(math.hypot(g.dx - r.dx, g.dy - r.dy))
        dist.append(math.hypot(g.dx, g.dy) / max(math.hypot(r.dx, r.dy), 1e-6))
        print(f"{s:>5} {g.yaw:>10.2f} {r.yaw:>12.2f} {ratios[-1]:>6.2f} {math.hypot(g.dx, g.dy):>12.2f} "
              f"{math.hypot(r.dx, r.dy):>14.2f} {apart[-1]:>12.3f}")
    figures = {"gait": args.gait, "yaw_ratio_min_x": round(min(ratios), 3), "yaw_ratio_mean_x": round(sum(ratios) / len(ratios), 3),
               "distance_ratio_mean_x": round(sum(dist) / len(dist), 3),
               "end_apart_max_m": round(max(apart), 3), "end_apart_mean_m": round(sum(apart) / len(apart), 3)}
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
