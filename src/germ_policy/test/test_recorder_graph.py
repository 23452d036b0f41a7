"""The issue's format check on the real graph.

sim_node + locomotion_node + expert_node + recorder_node run as separate
processes (as `germ up --driver expert --record DIR` starts them); the
recorded bag and the headless collector's bag for the same family and seed
must have the same topics and types, and both must decode with plain
rosbags and with mcap + mcap-ros2-support, independent of this project.
"""
from __future__ import annotations

import random
import time

from germ_policy.collect import CollectConfig, collect
from germ_policy.data import episode_bag as eb
from germ_policy.launcher import Graph, graph_nodes

from episode_fixtures import third_party_decode

FAMILY, SEED, PX = "distinguish", 0, 64  # a short episode with the expert


def test_live_graph_bag_equals_collector_bag_format(tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(random.randint(50, 200)))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    live_dir = tmp_path / "live"
    nodes = graph_nodes("expert", record=str(live_dir), family=FAMILY, seed=SEED, rtf=0.0)
    nodes[0].params.update(image_width=PX, image_height=PX)
    def finished():
        return eb.list_episode_bags(live_dir) if live_dir.exists() else []

    with Graph(nodes, log_dir=tmp_path / "logs"):
        end = time.monotonic() + 150
        while time.monotonic() < end and not finished():
            time.sleep(0.5)
    logs = {p.name: p.read_text()[-2000:] for p in (tmp_path / "logs").glob("*.log")}
    bags = finished()
    assert len(bags) >= 1, f"no finished bag from the live graph; logs: {logs}"
    live = bags[0]

    cfg = CollectConfig(families=(FAMILY,), episodes=1, seed=SEED, workers=1, image_size=PX,
                        out=tmp_path / "collected")
    (res,) = collect(cfg, progress=False)
    collected = cfg.out / res["episode_id"]

    a, b = third_party_decode(live), third_party_decode(collected)
    assert {t: ty for t, (ty, _) in a.items()} == {t: ty for t, (ty, _) in b.items()} == eb.TOPICS
    for topic in eb.TOPICS:
        if topic == eb.EXPERT_TOPIC:  # DAgger labels: registered in every bag, written only by --driver dagger
            assert a[topic][1] == b[topic][1] == 0
        else:
            assert a[topic][1] > 0 and b[topic][1] > 0, topic
    with eb.EpisodeBagReader(live) as rl, eb.EpisodeBagReader(collected) as rc:
        assert (rl.meta.family, rl.meta.seed, rl.meta.instruction) == (rc.meta.family, rc.meta.seed, rc.meta.instruction)
        assert rl.meta.outcome in ("success", "failure", "timeout") and rl.meta.driver == "live"
        sl, sc = rl.read_steps(), rc.read_steps()
    assert sl.frames.shape[1:] == sc.frames.shape[1:] == (PX, PX, 3)
