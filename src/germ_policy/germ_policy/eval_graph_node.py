"""`germ eval --ros`: the evaluation's episodes through the real node graph.

Starts sim_node (as fast as the graph sustains, lockstep with the
controller), locomotion_node and the driver node (policy_node or
expert_node), then for each episode calls /sim/reset_episode and waits for
/episode/status to end.  Results have the same form as in-process ones.
"""
from __future__ import annotations

import time
from pathlib import Path

import rclpy
from rclpy.node import Node
from tqdm import tqdm

from germ_policy.launcher import Graph, graph_nodes
from quard_msgs.msg import EpisodeStatus, HighLevelCommand
from quard_msgs.srv import ResetEpisode

STATE_NAMES = {1: "success", 2: "failure", 3: "timeout"}


class EvalClient(Node):
    def __init__(self):
        super().__init__("germ_eval")
        self.status: EpisodeStatus | None = None
        self.create_subscription(EpisodeStatus, "/episode/status", self.on_status, 10)
        self.commands = 0
        self.create_subscription(HighLevelCommand, "/high_level_command", self.on_command, 10)
        self.reset = self.create_client(ResetEpisode, "/sim/reset_episode")

    def on_status(self, msg: EpisodeStatus) -> None:
        self.status = msg

    def on_command(self, msg: HighLevelCommand) -> None:
        self.commands += 1

    def wait_for_driver(self, timeout_s: float) -> bool:
        """Until the driver's first command: an episode started earlier would lose its first
        seconds to the policy's model load."""
        end = time.monotonic() + timeout_s
        while self.commands == 0 and time.monotonic() < end:
            rclpy.spin_once(self, timeout_sec=0.05)
        return self.commands > 0

    def run_episode(self, job, wall_timeout: float = 300.0) -> dict:
        # The gait word travels too: without it the graph ran the drawn gait, not --gaits'.
        req = ResetEpisode.Request(family=job.family, seed=int(job.seed), target=job.target,
                                   instruction=job.instruction, gait=job.gait)
        future = self.reset.call_async(req)
        rclpy.spin_until_future_complete(self, future, timeout_sec=30)
        res = future.result()
        base = {"family": job.family, "seed": job.seed, "instruction": job.instruction, "target": job.target,
                "split": job.split, "scene": job.scene, "timeout": job.timeout, "gait": job.gait}
        if res is None or not res.success:
            return {**base, "status": "invalid", "success": False, "elapsed": 0.0,
                    "detail": res.message if res else "no answer from /sim/reset_episode"}
        end = time.monotonic() + wall_timeout
        while time.monotonic() < end:
            rclpy.spin_once(self, timeout_sec=0.05)
            s = self.status
            if s is not None and s.episode_id == res.episode_id and s.state in STATE_NAMES:
                return {**base, "family": s.family, "instruction": s.instruction, "status": STATE_NAMES[s.state],
                        "success": s.state == EpisodeStatus.SUCCESS, "detail": s.detail,
                        "elapsed": round(s.elapsed, 2)}
        return {**base, "family": job.family, "instruction": res.instruction, "status": "timeout",
                "success": False, "detail": f"no result within {wall_timeout:.0f} s wall", "elapsed": 0.0}


def run_through_graph(jobs, cfg, progress: bool = True) -> list[dict]:
    if any(j.scene or j.timeout for j in jobs):
        raise ValueError("--ros runs the simulator's own scenes: scene overrides and timeouts are "
                         "in-process only (drop --ros)")
    splits = {j.split for j in jobs}
    if len(splits) > 1:
        raise ValueError(f"--ros runs one split per simulator, got {sorted(splits)}: evaluate them separately")
    # Real time by default: the simulator does not wait for the policy, and faster than real
    # time its 5 Hz commands came at irregular stamps (two in one instant, then none for 0.4 s).
    nodes = graph_nodes(driver=cfg.driver, checkpoint=cfg.checkpoint, family="", rtf=cfg.ros_rtf, source="eval",
                        split=splits.pop() if splits else "seen")
    rclpy.init()
    client = EvalClient()
    results = []
    with Graph(nodes, log_dir=Path(cfg.out) / "logs") as graph:
        if not client.reset.wait_for_service(timeout_sec=120):
            raise RuntimeError(f"sim_node did not come up: {graph.dead()}")
        if not client.wait_for_driver(timeout_s=120):   # its model loaded: it commands (stands)
            raise RuntimeError(f"the {cfg.driver} node sent no command: {graph.dead()}; logs in {cfg.out}/logs")
        for job in tqdm(jobs, desc="eval (ROS graph)", unit="ep", disable=not progress):
            if graph.dead():
                raise RuntimeError(f"a node died: {graph.dead()}; logs in {cfg.out}/logs")
            results.append(client.run_episode(job))
    client.destroy_node()
    rclpy.try_shutdown()
    return results
