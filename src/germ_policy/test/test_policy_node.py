"""policy_node as a process, fed by this test: stale images -> stand; malformed images survived.

The model is a small randomly initialised GeRM (behaviour of the node, not
of a trained policy, is under test): its commands are never exactly the
stand command, so "standing" is observable.
"""
import itertools
import random
import subprocess
import sys
import time
from contextlib import contextmanager

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
import rclpy.executors  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402
from std_msgs.msg import String  # noqa: E402

import germ_policy.policy_node as policy_node_module  # noqa: E402
from _germ_testing import never_terminates, small_config  # noqa: E402
from germ_policy.policies.germ.modeling_germ import GermModel, save_pretrained  # noqa: E402
from low_level_ctrl import command_space as cs  # noqa: E402
from quard_msgs.msg import HighLevelCommand  # noqa: E402


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    import torch
    torch.manual_seed(0)
    return save_pretrained(never_terminates(GermModel(small_config("germ", pretrained_backbone=False))),
                           tmp_path_factory.mktemp("ckpt") / "random_germ")


class Feeder(Node):
    """Plays the simulator: /clock, camera frames, instruction; records the commands."""

    def __init__(self, ctx):
        super().__init__("policy_feeder", context=ctx)
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        self.image_pub = self.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
        self.instr_pub = self.create_publisher(String, "/instruction", 10)
        self.odom_pub = self.create_publisher(Odometry, "/odom", qos_profile_sensor_data)
        self.cmds: list[tuple[float, np.ndarray]] = []
        self.stamps: list[float] = []   # of the commands: the node's sim time when it decided
        self.frame_times: list[float] = []
        self.t = 0.0
        self.create_subscription(HighLevelCommand, "/high_level_command", self.on_command, 10)

    def on_command(self, m):
        self.cmds.append((self.t, cs.to_vector(m)))
        self.stamps.append(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)

    def image(self, rgb=None, **override):
        rgb = np.random.default_rng(int(self.t * 10)).integers(0, 255, (64, 64, 3), dtype=np.uint8) \
            if rgb is None else rgb
        msg = Image(height=rgb.shape[0], width=rgb.shape[1], encoding="rgb8", step=rgb.shape[1] * 3,
                    data=rgb.tobytes())
        for k, v in override.items():
            setattr(msg, k, v)
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(self.t), int((self.t % 1) * 1e9)
        self.image_pub.publish(msg)


def run_sim_time(feeder, executor, seconds, images=True, bad=None, rtf=1.0, gaps=None, odom=False):
    """Advance the fake clock in 10 ms steps; camera at 10 Hz unless images=False, or after
    ``gaps`` steps (cycled) between frames: an irregular camera; with ``odom``, /odom at every
    step (the robot walking along x at 0.5 m/s)."""
    steps = int(round(seconds / 0.01))
    gaps = itertools.cycle(gaps) if gaps else None
    next_frame = 0
    for i in range(steps):
        feeder.t = round(feeder.t + 0.01, 4)
        feeder.clock_pub.publish(Clock(clock=rclpy.time.Time(seconds=feeder.t).to_msg()))
        if odom:
            msg = Odometry()
            msg.pose.pose.position.x, msg.pose.pose.orientation.w = 0.5 * feeder.t, 1.0
            feeder.odom_pub.publish(msg)
        if gaps and i == next_frame:
            next_frame += next(gaps)
            feeder.frame_times.append(feeder.t)
            feeder.image()
        elif not gaps and round(feeder.t * 100) % 10 == 0:
            if bad is not None:
                feeder.image(**bad)
            elif images:
                feeder.image()
        end = time.monotonic() + 0.01 / rtf
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.002)


def is_stand(vec) -> bool:
    return np.allclose(vec, cs.stand(), atol=1e-5)


@contextmanager
def policy_node_process(checkpoint, monkeypatch, wait_for_odom=False):
    """policy_node as a process beside a Feeder on a localhost-only domain of its own, once it
    listens; yields (feeder, executor, proc, log), ``log`` getting the node's output when it stops."""
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(random.randint(100, 199)))
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    feeder = Feeder(ctx)
    executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
    executor.add_node(feeder)
    proc = subprocess.Popen([sys.executable, policy_node_module.__file__, "--ros-args",
                             "-p", "use_sim_time:=true", "-p", f"checkpoint:={checkpoint}",
                             "-p", "stale_after:=1.0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    log = []
    try:
        end = time.monotonic() + 120   # model + sentence encoder load
        pubs = [feeder.instr_pub] + ([feeder.odom_pub] if wait_for_odom else [])
        while time.monotonic() < end and any(p.get_subscription_count() == 0 for p in pubs):
            run_sim_time(feeder, executor, 0.1, images=False, rtf=10)
            assert proc.poll() is None, proc.stdout.read()
        time.sleep(1.0)
        yield feeder, executor, proc, log
    finally:
        proc.terminate()
        try:
            log.append(proc.communicate(timeout=10)[0])
        except subprocess.TimeoutExpired:
            proc.kill()
        feeder.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_policy_node_stands_on_stale_images_and_survives_malformed_ones(checkpoint, monkeypatch):
    with policy_node_process(checkpoint, monkeypatch) as (feeder, executor, proc, log):
        feeder.instr_pub.publish(String(data="Go to the red cube quickly with a trotting gait."))
        t_instr = feeder.t
        run_sim_time(feeder, executor, 4.0)
        acting = [v for t, v in feeder.cmds if t > t_instr + 2.0]
        assert acting and not any(is_stand(v) for v in acting), "policy did not act on fresh images"
        # It decides on a period's first frame as the frame arrives, not on a free-running timer:
        # with an irregular camera (~10 Hz) each decision follows a frame within a clock step.
        n = len(feeder.cmds)
        run_sim_time(feeder, executor, 3.0, gaps=(8, 12, 9, 11, 13, 7))
        stamps = feeder.stamps[n + 2:]
        lag = [s - max(f for f in feeder.frame_times if f <= s + 1e-6) for s in stamps]
        assert len(stamps) >= 10 and max(lag) < 0.025, f"decisions not on the frames: lags {lag}"
        assert 0.15 < np.median(np.diff(stamps)) < 0.25, stamps

        # Images stop: within stale_after (+ one tick) the node commands a stand.
        feeder.cmds.clear()
        run_sim_time(feeder, executor, 2.5, images=False)
        late = [v for t, v in feeder.cmds if t > feeder.t - 1.0]
        assert late and all(is_stand(v) for v in late), "robot not stopped on stale images"

        # Malformed frames are refused (node keeps running, robot keeps standing) ...
        for bad in ({"data": bytes(100)}, {"encoding": "yuv422"}, {"width": 0}, {"step": 3}):
            run_sim_time(feeder, executor, 0.3, bad=bad)
            assert proc.poll() is None, f"policy_node died on {bad}"
        assert all(is_stand(v) for t, v in feeder.cmds[-3:])
        # ... a frame of another size is resized and used.
        feeder.cmds.clear()
        for _ in range(15):
            run_sim_time(feeder, executor, 0.1, images=False)
            feeder.image(np.full((48, 80, 3), 120, np.uint8))
        assert not is_stand(feeder.cmds[-1][1]) and proc.poll() is None
    assert "camera frame refused" in "".join(log) and "truncated" in "".join(log)


def test_an_ego_motion_policy_node_acts_only_on_fresh_odometry(tmp_path, monkeypatch):
    """A checkpoint with ego_motion subscribes /odom: without odometry, or with odometry gone
    stale, it stands while images keep coming; with both it acts."""
    import torch
    torch.manual_seed(0)
    ckpt = save_pretrained(never_terminates(GermModel(small_config("germ", pretrained_backbone=False,
                                                                   ego_motion=True))), tmp_path / "ego_germ")
    with policy_node_process(ckpt, monkeypatch, wait_for_odom=True) as (feeder, executor, proc, _):
        feeder.instr_pub.publish(String(data="Stop the red ball quickly with a trotting gait."))
        run_sim_time(feeder, executor, 2.0)                       # images, no odometry
        assert feeder.cmds and all(is_stand(v) for _, v in feeder.cmds[-5:]), "acted without odometry"
        feeder.cmds.clear()
        run_sim_time(feeder, executor, 3.0, odom=True)
        acting = [v for t, v in feeder.cmds if t > feeder.t - 1.5]
        assert acting and not any(is_stand(v) for v in acting), "did not act on images and odometry"
        feeder.cmds.clear()
        run_sim_time(feeder, executor, 2.5)                       # odometry stops, images go on
        late = [v for t, v in feeder.cmds if t > feeder.t - 1.0]
        assert late and all(is_stand(v) for v in late), "robot not stopped on stale odometry"
