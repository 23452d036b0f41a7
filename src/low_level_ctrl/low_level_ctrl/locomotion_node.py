"""locomotion_node: /high_level_command + /odom + /joint_states -> /joint_targets.

A thin adapter over low_level_ctrl.locomotion.Locomotion, which clamps,
rejects NaN and stands the robot when commands go stale.  It ticks on the
robot's state, not on a timer: once /odom and /joint_states of a new instant
have both arrived (StateSync), at most ``rate_hz`` times per second of their
stamps, and stamps its targets with that instant.  Runs on sim time
(use_sim_time) so that it follows the simulator at any real-time factor.
No state, no targets: the simulator then holds its stand pose.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import rclpy
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rclpy.time import Time
from sensor_msgs.msg import JointState

from low_level_ctrl import command_space as cs
from low_level_ctrl.locomotion import Locomotion, LocomotionConfig
from low_level_ctrl.state_sync import StateSync
from quard_msgs.msg import EpisodeStatus, HighLevelCommand, JointTargets

JOINT_NAMES = tuple(f"{leg}_{part}_joint" for leg in ("FL", "FR", "RL", "RR") for part in ("hip", "thigh", "calf"))


def base_state_from_odom(msg: Odometry) -> SimpleNamespace:
    """The controller's view of the trunk; twist is in the body frame (REP 105)."""
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    quat = np.array([o.w, o.x, o.y, o.z])
    w, x, y, z = quat
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    v_body = np.array([msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.linear.z])
    w_body = np.array([msg.twist.twist.angular.x, msg.twist.twist.angular.y, msg.twist.twist.angular.z])
    return SimpleNamespace(pos=np.array([p.x, p.y, p.z]), quat=quat, lin_vel_body=v_body,
                           lin_vel_world=rot @ v_body, ang_vel_body=w_body)


def stamp_s(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


class LocomotionNode(Node):
    def __init__(self):
        super().__init__("locomotion")
        self.declare_parameter("rate_hz", 100.0)     # the most control ticks per second of state
        self.declare_parameter("stale_after", 0.5)
        self.loco = Locomotion(LocomotionConfig(stale_after=self.get_parameter("stale_after").value))
        self.sync = StateSync(period=1.0 / float(self.get_parameter("rate_hz").value))
        self.pub = self.create_publisher(JointTargets, "/joint_targets", 10)
        self.create_subscription(HighLevelCommand, "/high_level_command", self.on_command, 10)
        self.create_subscription(Odometry, "/odom", self.on_odom, qos_profile_sensor_data)
        self.create_subscription(JointState, "/joint_states", self.on_joints, qos_profile_sensor_data)
        self.create_subscription(EpisodeStatus, "/episode/status", self.on_status, 10)

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def on_command(self, msg: HighLevelCommand) -> None:
        error = self.loco.set_command(cs.to_vector(msg), self.now_s())
        if error:
            self.get_logger().error(f"rejected command: {error}; holding a safe stand",
                                    throttle_duration_sec=1.0)

    def on_status(self, msg: EpisodeStatus) -> None:
        if msg.state == EpisodeStatus.RUNNING and self.loco.start_episode(msg.episode_id, stamp_s(msg)):
            self.sync.reset()   # tick on the new robot's first state
            self.get_logger().info(f"episode {msg.episode_id}: controller reset")

    def on_odom(self, msg: Odometry) -> None:
        self.control(self.sync.add_base(stamp_s(msg), base_state_from_odom(msg)))

    def on_joints(self, msg: JointState) -> None:
        index = {n: i for i, n in enumerate(msg.name)}
        try:
            order = [index[n] for n in JOINT_NAMES]
        except KeyError as err:
            self.get_logger().error(f"/joint_states lacks joint {err}", throttle_duration_sec=5.0)
            return
        q = np.asarray(msg.position, float)[order]
        dq = np.asarray(msg.velocity, float)[order] if len(msg.velocity) else np.zeros(12)
        self.control(self.sync.add_joints(stamp_s(msg), q, dq))

    def control(self, state) -> None:
        """One control tick on a complete state (t, base, q, dq); None: not due."""
        if state is None:
            return
        t, base, q, dq = state
        targets = self.loco.step(base, q, dq, t)
        msg = JointTargets(name=list(JOINT_NAMES), position=[float(v) for v in targets])
        msg.header.stamp = Time(nanoseconds=round(t * 1e9)).to_msg()
        self.pub.publish(msg)


def main(args=None):
    rclpy.init(args=args)
    node = LocomotionNode()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
