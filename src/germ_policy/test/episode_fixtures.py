"""Synthetic episode streams for the data tests (no simulator needed).

``episode_stream`` yields the messages of one episode in time order, as the
simulator, locomotion and policy would publish them: status, instruction,
10 Hz camera, 50 Hz odometry / joint states, 5 Hz commands, final status.
Frames carry their index in the red channel so tests can check alignment.
"""
from __future__ import annotations

import numpy as np

from germ_policy.data import episode_bag as eb
from low_level_ctrl import command_space

SEC = 1_000_000_000
JOINTS = [f"{leg}_{j}_joint" for leg in ("FL", "FR", "RL", "RR") for j in ("hip", "thigh", "calf")]


def episode_stream(meta: eb.EpisodeMeta, seconds: float = 2.0, hw=(32, 32), final=eb.SUCCESS, seed=0, t0=SEC,
                   expert: bool = False, spin: float = 0.0):
    """Yield (topic, stamp_ns, rosbags message) for one episode; ``expert``: with a DAgger label
    (/expert_command: the command with vy = 0.2) beside every command.  The base walks along x
    at 0.5 m/s, or with ``spin`` (rad per 50 Hz tick) turns on the spot at the origin."""
    rng = np.random.default_rng(seed)
    yield eb.STATUS_TOPIC, t0, eb.status_msg(t0, meta, eb.RUNNING, 0.0)
    yield "/instruction", t0, eb.string_msg(meta.instruction)
    ticks = int(round(seconds * 50))  # 50 Hz base rate
    for k in range(ticks):
        t = t0 + k * SEC // 50
        if k % 5 == 0:  # 10 Hz camera
            img = rng.integers(0, 255, (*hw, 3), dtype=np.uint8)
            img[..., 0] = min(k // 5, 255)
            yield "/camera/image_raw", t, eb.image_msg(t, img)
        if k % 10 == 0:  # 5 Hz command; the last tick before the end says terminate
            cmd = command_space.STAND.copy()
            cmd[0] = 0.1 * (k // 10 % 10)
            cmd[-1] = 1.0 if k + 10 >= ticks else 0.0
            yield "/high_level_command", t, eb.command_msg(t, cmd)
            if expert:
                yield eb.EXPERT_TOPIC, t, eb.command_msg(t, np.r_[cmd[:1], 0.2, cmd[2:]])
        q = rng.normal(size=12)
        if spin:
            yaw = spin * k
            yield "/odom", t, eb.odom_msg(t, [0, 0, 0.3], [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)], [0, 0, 0],
                                          [0, 0, spin * 50])
        else:
            yield "/odom", t, eb.odom_msg(t, [0.01 * k, 0, 0.3], [1, 0, 0, 0], [0.5, 0, 0], [0, 0, 0.1])
        yield "/joint_states", t, eb.joint_state_msg(t, JOINTS, q, q * 0.1, q * 0.01)
        yield "/joint_targets", t, eb.joint_targets_msg(t, JOINTS, q)
        if k and k % 50 == 0:  # 1 Hz status
            yield eb.STATUS_TOPIC, t, eb.status_msg(t, meta, eb.RUNNING, k / 50)
    t_end = t0 + ticks * SEC // 50
    yield eb.STATUS_TOPIC, t_end, eb.status_msg(t_end, meta, final, seconds, detail="synthetic")


def write_episode(root, episode_id="ep", source="demo", family="go_to", final=eb.SUCCESS, seconds=2.0,
                  hw=(32, 32), seed=0, instruction="Go to the red cube slowly with a trotting gait.", expert=False,
                  spin=0.0):
    """Write one synthetic episode bag with EpisodeBagWriter (the collector's path); returns its path."""
    meta = eb.EpisodeMeta(episode_id, family=family, instruction=instruction, seed=seed, source=source)
    with eb.EpisodeBagWriter(root, meta) as w:
        for topic, stamp, msg in episode_stream(meta, seconds, hw, final, seed, expert=expert, spin=spin):
            w.write(topic, stamp, msg)
        return w.close(outcome=eb.OUTCOME_OF_STATE[final], reward=1.0 if final == eb.SUCCESS else 0.0,
                       detail="synthetic")


def third_party_decode(bag) -> dict[str, tuple[str, int]]:
    """topic -> (type, decoded messages) with rosbags' AnyReader and with mcap + mcap-ros2-support only."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        counts = {c.topic: [c.msgtype, 0] for c in reader.connections}
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            counts[conn.topic][1] += 1
    (mcap_file,) = bag.glob("*.mcap")
    with open(mcap_file, "rb") as f:
        mreader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = mreader.get_summary()
        mcounts = {ch.topic: [summary.schemas[ch.schema_id].name, 0] for ch in summary.channels.values()}
        for _, channel, _, _ in mreader.iter_decoded_messages():
            mcounts[channel.topic][1] += 1
    assert counts == mcounts
    return {t: tuple(v) for t, v in counts.items()}
