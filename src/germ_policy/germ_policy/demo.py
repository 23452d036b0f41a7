"""`./germ demo`: the stack's main job, end to end.

Brings up sim_node + locomotion_node + a driver (policy_node with a
checkpoint, or the privileged expert) + recorder_node as separate
processes, gives the instruction, waits for the episode to end, reports
success, and leaves behind the episode bag and an MP4 of the head camera
beside a chase view.  ``--square`` instead trots a square with no task and
prints how well the commanded velocities were tracked.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from germ_policy.launcher import ROOT, Graph, graph_nodes

DEFAULT_INSTRUCTION = "Go to the red cube quickly with a trotting gait."
DEFAULT_CHECKPOINT = ROOT / "checkpoints" / "germ_tiny"
STATES = {0: "RUNNING", 1: "SUCCESS", 2: "FAILURE", 3: "TIMEOUT", 4: "IDLE"}


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="germ demo", description=__doc__.splitlines()[0])
    ap.add_argument("instruction", nargs="?", default=DEFAULT_INSTRUCTION,
                    help=f'what the robot should do (default: "{DEFAULT_INSTRUCTION}")')
    ap.add_argument("--driver", choices=["auto", "policy", "expert"], default="auto",
                    help="auto: the GeRM policy if a checkpoint is there, else the privileged expert")
    ap.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    ap.add_argument("--square", action="store_true", help="trot a square (no task) and print tracking errors")
    # Seed 1: a scene the committed checkpoint completes on the default instruction (through the
    # graph, 2 of 2 runs in the twelfth session, as its predecessors did). It completes ~46 % of
    # random seen episodes (docs/results.md), so other seeds often show its failures.
    ap.add_argument("--seed", type=int, default=1, help="scene seed (default 1, see docs/results.md)")
    ap.add_argument("--rtf", type=float, default=1.0, help="real-time factor of the simulator")
    ap.add_argument("--timeout", type=float, default=240.0, help="wall-clock seconds before giving up")
    ap.add_argument("--out", default="", help="output folder (default out/demo-TIMESTAMP)")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = Path(args.out or ROOT / "out" / time.strftime("demo-%Y%m%d-%H%M%S")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    video = out / "episode.mp4"
    import rclpy  # only now: `germ demo --help` needs no ROS
    from germ_policy.demo_node import DemoNode

    if args.square:
        nodes = graph_nodes(driver="none", family="", rtf=args.rtf, video=str(video))
    else:
        driver = args.driver
        if driver == "auto":
            ckpt = Path(args.checkpoint)   # a checkpoint folder or a training run (latest.json)
            driver = "policy" if (ckpt / "model.safetensors").exists() or (ckpt / "latest.json").exists() \
                else "expert"
        print(f"germ demo: driver = {driver}" + (f" ({args.checkpoint})" if driver == "policy" else
              " (privileged expert; no trained checkpoint found)" if args.driver == "auto" else ""))
        nodes = graph_nodes(driver=driver, checkpoint=args.checkpoint if driver == "policy" else "",
                            record=str(out / "bags"), seed=args.seed, rtf=args.rtf, video=str(video),
                            instruction=args.instruction, source="eval")
    print(f"germ demo: starting {', '.join(n.name for n in nodes)}; logs in {out}")
    rclpy.init()
    node = DemoNode()
    graph = Graph(nodes, log_dir=out / "logs").start()
    code = 1
    try:
        if not node.wait_for(lambda: node.odom is not None or graph.dead(), 60) or graph.dead():
            print(f"germ demo: the graph did not come up: {graph.dead() or 'no /odom'}", file=sys.stderr)
            return 1
        if args.square:
            code = report_square(node.drive_square())
        else:
            code = watch_episode(node, graph, args.timeout)
    except KeyboardInterrupt:
        print("\ngerm demo: interrupted")
        code = 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        graph.stop(timeout=10)
    print(f"germ demo: video {video}" + ("" if video.exists() else " (missing!)"))
    bags = sorted((out / "bags").glob("*")) if (out / "bags").exists() else []
    if bags:
        print(f"germ demo: bag {bags[-1]}")
    return code if video.exists() else 1


def watch_episode(node, graph, timeout: float) -> int:
    done = lambda: node.status is not None and node.status.state in (1, 2, 3)  # noqa: E731
    ok = node.wait_for(lambda: done() or bool(graph.dead()), timeout)
    if not ok or not done():
        print(f"germ demo: no episode result within {timeout:.0f} s {graph.dead() or ''}", file=sys.stderr)
        return 1
    s = node.status
    print(f"germ demo: {STATES[s.state]} after {s.elapsed:.1f} s sim time: {s.instruction!r} ({s.detail})")
    node.spin_for(1.0)   # let the recorder close the bag
    return 0 if s.state == 1 else 2


def report_square(rows) -> int:
    print(f"\n{'segment':>8} {'cmd vx':>7} {'cmd wz':>7} {'got vx':>7} {'got vy':>7} {'got wz':>7} {'error':>6}")
    for i, r in enumerate(rows):
        m = r["measured"]
        print(f"{i:>8} {r['vx']:>7.2f} {r['wz']:>7.2f} {m[0]:>7.2f} {m[1]:>7.2f} {m[2]:>7.2f} {r['error']:>6.3f}")
    mean = sum(r["error"] for r in rows) / len(rows)
    print(f"mean tracking error: {mean:.3f} (m/s and rad/s combined)")
    return 0
