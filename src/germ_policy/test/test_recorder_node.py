"""recorder_node against a live ROS graph (a test publisher node in this process).

The publisher sends a synthetic episode as typed rclpy messages; the
recorder, a separate process, must write one finished bag whose messages
equal what EpisodeBagWriter (the collector's path) writes for the same
messages.  (Compared after a rosbags round trip: CDR alignment padding is
left unzeroed by rclpy, so raw bytes differ in padding only.)  A SIGKILL mid-episode must leave nothing finished-looking.
"""
from __future__ import annotations

import itertools
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from germ_policy.data import episode_bag as eb
from germ_policy.data.dataset import EpisodeDataset, index_bags
from germ_policy.recorder_node import _ros_class

from episode_fixtures import episode_stream, third_party_decode, write_episode


@pytest.fixture()
def ros(monkeypatch):
    """An rclpy context in a domain of its own; the recorder subprocess inherits the env."""
    domain = random.randint(50, 200)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = Node("episode_publisher", context=ctx)
    pubs = {}
    for topic, msgtype in eb.TOPICS.items():
        reliable = topic in ("/instruction", "/high_level_command", "/episode/status")
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT)
        pubs[topic] = node.create_publisher(_ros_class(msgtype), topic, qos)
    yield node, pubs
    node.destroy_node()
    rclpy.shutdown(context=ctx)


def start_recorder(out: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "germ_policy.recorder_node", "--ros-args", "-p", f"output_dir:={out}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def wait_for(cond, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def wait_connected(pubs, proc) -> None:
    wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()) or proc.poll() is not None,
             30, "the recorder to subscribe")
    assert proc.poll() is None, f"recorder died: {proc.stdout.read()}"


def warm_up(pubs, out: Path, timeout: float = 30) -> None:
    """Publish short throwaway episodes until one arrives with every stream in it.

    The publisher seeing a subscription does not mean the recorder has matched the
    publisher yet (discovery completes on each side on its own); best-effort samples
    sent before that are dropped, so a test episode sent at once could lose a stream."""
    end = time.monotonic() + timeout
    for k in itertools.count():
        meta = eb.EpisodeMeta(f"warm_up_{k}", family="go_to", instruction="Go to the red cube.", seed=k)
        publish(pubs, episode_stream(meta, seconds=0.3, seed=k))
        wait_for(lambda: (out / meta.episode_id / "metadata.yaml").exists(), 20, "a warm-up bag")
        topics = {topic for topic, _, _ in eb.EpisodeBagReader(out / meta.episode_id).messages()}
        if topics >= {"/camera/image_raw", "/odom", "/joint_states"} or time.monotonic() > end:
            return
        time.sleep(0.5)


def publish(pubs, items, pace_s=0.002) -> None:
    """Publish rosbags messages as typed rclpy messages (rclpy serialises them itself)."""
    for topic, _, msg in items:
        cls = _ros_class(eb.TOPICS[topic])
        pubs[topic].publish(deserialize_message(eb.serialize(msg, eb.TOPICS[topic]), cls))
        time.sleep(pace_s)  # keep best-effort queues from overflowing


def test_recorder_writes_one_bag_equal_to_the_collector_format(ros, tmp_path):
    node, pubs = ros
    out = tmp_path / "live"
    proc = start_recorder(out)
    try:
        wait_connected(pubs, proc)
        warm_up(pubs, out)
        meta = eb.EpisodeMeta("live_ep_7", family="go_to", instruction="Go to the red cube.", seed=7, source="eval")
        items = list(episode_stream(meta, seconds=1.0, seed=7))
        publish(pubs, items)
        wait_for(lambda: (out / "live_ep_7" / "metadata.yaml").exists(), 20, "the finished bag")
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)

    reader = eb.EpisodeBagReader(out / "live_ep_7")
    assert reader.meta.outcome == "success" and reader.meta.reward == 1.0
    assert reader.meta.family == "go_to" and reader.meta.seed == 7 and reader.meta.source == "eval"
    assert reader.topics == eb.TOPICS
    sent = {}
    for topic, stamp, msg in items:
        sent.setdefault(topic, []).append((stamp, eb.serialize(msg, eb.TOPICS[topic])))
    got = {}
    for topic, stamp, msg in reader.messages():
        got.setdefault(topic, []).append((stamp, eb.serialize(msg, eb.TOPICS[topic])))
    # Reliable topics arrive complete; log time = header stamp; content equal.
    for topic in ("/high_level_command", "/episode/status", "/instruction"):
        assert got[topic] == sent[topic], topic
    # Best-effort streams (a loaded machine may drop some): what arrived equals what was sent.
    for topic in ("/camera/image_raw", "/odom", "/joint_states"):
        assert got[topic] and set(got[topic]) <= set(sent[topic]), topic
    steps = reader.read_steps()
    assert steps.outcome == "success" and len(steps.commands) == 5
    assert not list((out / eb.PARTIAL_DIR).glob("*")) if (out / eb.PARTIAL_DIR).exists() else True


def test_sigkill_mid_episode_leaves_no_finished_episode(ros, tmp_path):
    node, pubs = ros
    out = tmp_path / "live"
    good = write_episode(out, "good_episode")  # an earlier, finished episode
    assert len(index_bags(out, progress=False)) == 1  # index cache written
    proc = start_recorder(out)
    try:
        wait_connected(pubs, proc)
        meta = eb.EpisodeMeta("killed_ep", family="stop", instruction="Stop the red ball.", seed=1)
        items = list(episode_stream(meta, seconds=2.0, seed=1))
        publish(pubs, items[: len(items) // 2])  # half an episode: no final status
        wait_for(lambda: (out / eb.PARTIAL_DIR / "killed_ep").exists(), 20, "the partial bag")
        time.sleep(0.3)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)

    assert not (out / "killed_ep").exists()
    assert eb.list_episode_bags(out) == [good]
    entries = index_bags(out, progress=False)
    assert [e.name for e in entries if e.ok] == ["good_episode"]
    (bad,) = [e for e in entries if not e.ok]
    assert bad.name == "killed_ep" and "unfinished" in bad.error
    ds = EpisodeDataset(out, progress=False)
    assert {s["episode"] for s in (ds[i] for i in range(len(ds)))} == {"good_episode"}
    assert ("killed_ep", bad.error) in ds.skipped
    # The partial bag itself is refused by the reader, not crashed on.
    with pytest.raises(eb.BagError):
        eb.EpisodeBagReader(out / eb.PARTIAL_DIR / "killed_ep")


def test_collector_and_recorder_bags_have_the_same_format(ros, tmp_path):
    """The collector's bag, replayed on the ROS graph, recorded by recorder_node: same topics and types."""
    from germ_policy.collect import CollectConfig, collect

    node, pubs = ros
    cfg = CollectConfig(families=("go_to",), episodes=1, workers=1, seed=11, out=tmp_path / "collected",
                        image_size=64, max_seconds=1.0)
    (result,) = collect(cfg, progress=False)
    collected = cfg.out / result["episode_id"]
    proc = start_recorder(tmp_path / "live")
    try:
        wait_connected(pubs, proc)
        with eb.EpisodeBagReader(collected) as r:
            publish(pubs, list(r.messages()), pace_s=0.003)
        live = tmp_path / "live" / result["episode_id"]
        wait_for(lambda: (live / "metadata.yaml").exists(), 20, "the recorded bag")
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)

    a, b = third_party_decode(collected), third_party_decode(live)
    assert {t: ty for t, (ty, _) in a.items()} == {t: ty for t, (ty, _) in b.items()} == eb.TOPICS
    for topic in ("/high_level_command", "/episode/status", "/instruction"):
        assert a[topic][1] == b[topic][1] > 0, topic
    with eb.EpisodeBagReader(collected) as rc, eb.EpisodeBagReader(live) as rl:
        assert (rl.meta.family, rl.meta.seed, rl.meta.outcome) == (rc.meta.family, rc.meta.seed, rc.meta.outcome)
        sc, sl = rc.read_steps(), rl.read_steps()
    assert np.array_equal(sc.commands, sl.commands)


def test_messages_overtaken_by_the_status_are_kept(ros, tmp_path):
    """ROS runs callbacks of different topics in no fixed order: the bag must not lose the edges."""
    node, pubs = ros
    out = tmp_path / "live"
    proc = start_recorder(out)
    try:
        wait_connected(pubs, proc)
        meta = eb.EpisodeMeta("reordered", family="go_to", instruction="Go to the red cube.", seed=3)
        items = list(episode_stream(meta, seconds=1.0, seed=3))
        first_image = next(i for i, it in enumerate(items) if it[0] == "/camera/image_raw")
        last_cmd = max(i for i, it in enumerate(items) if it[0] == "/high_level_command")
        order = [items[first_image]] + [it for i, it in enumerate(items[:-1]) if i != first_image]
        order.insert(order.index(items[last_cmd]), items[-1])  # final status before the last command
        # The early frame is best effort, and DDS may drop a best-effort sample sent
        # before both ends have matched: first a frame older than the episode
        # (the recorder drops it as belonging to no episode), then the early one,
        # each with time to arrive before the burst.
        stale = eb.image_msg(items[first_image][1] - 10**9, np.zeros((32, 32, 3), np.uint8))
        publish(pubs, [("/camera/image_raw", 0, stale)], pace_s=0.5)
        publish(pubs, order[:1], pace_s=0.3)
        publish(pubs, order[1:], pace_s=0.003)
        wait_for(lambda: (out / "reordered" / "metadata.yaml").exists(), 20, "the finished bag")
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)
    with eb.EpisodeBagReader(out / "reordered") as r:
        steps = r.read_steps()
        first_frame_t = next(t for _, t, _ in r.messages(["/camera/image_raw"]))
    assert len(steps.commands) == 5 and steps.commands[-1, -1] == 1.0  # the late terminate command is in
    assert first_frame_t == items[first_image][1]  # the frame that came before RUNNING is in
