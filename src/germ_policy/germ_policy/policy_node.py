"""policy_node: GeRM in the ROS graph.

Subscribes /camera/image_raw, /instruction and /episode/status (and /odom for a
policy that reads its own motion, GermConfig.ego_motion); publishes
/high_level_command at a fixed rate (default 5 Hz) from the greedy
autoregressive decode: on the first camera frame of each period as it
arrives (``decide_on_frames``, so the command is as late as the decode and
no later), and on a timer while no frames come.  All decisions (history,
staleness, malformed images, stand commands) are made by
germ_policy.policy_runtime.
"""
from __future__ import annotations

import rclpy
import rclpy.executors
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image
from std_msgs.msg import String

from low_level_ctrl import command_space as cs
from germ_policy.policy_runtime import PolicyRuntime, RuntimeConfig, yaw_from_quaternion
from quard_msgs.msg import EpisodeStatus, HighLevelCommand

DONE_STATES = (EpisodeStatus.SUCCESS, EpisodeStatus.FAILURE, EpisodeStatus.TIMEOUT)


def load_policy(checkpoint: str, threads: int):
    import torch
    from germ_policy.policies.germ.modeling_germ import GermPolicy
    torch.set_num_threads(max(1, threads))
    policy = GermPolicy.load(checkpoint)
    policy.warm_up()   # before /instruction is subscribed: no multi-second stall on the first one
    return policy


class PolicyNode(Node):
    def __init__(self, policy=None):
        super().__init__("policy")
        p = self.declare_parameter
        p("checkpoint", "")
        p("rate_hz", 5.0)
        p("stale_after", 1.0)
        p("threads", 1)
        p("follow_episode_instruction", True)   # take the instruction of a new sim episode
        p("decide_on_frames", True)   # decide on a period's first frame as it arrives (else on the timer)
        g = lambda n: self.get_parameter(n).value  # noqa: E731
        if policy is None:
            if not g("checkpoint"):
                raise SystemExit("policy_node: set the 'checkpoint' parameter to a trained GeRM checkpoint")
            policy = load_policy(g("checkpoint"), int(g("threads")))
        size = tuple(getattr(getattr(getattr(policy, "model", None), "config", None), "image_size", (128, 128)))
        self.period = 1.0 / float(g("rate_hz"))
        self.runtime = PolicyRuntime(policy, RuntimeConfig(stale_after=float(g("stale_after")), image_size=size,
                                                           period=self.period))
        if self.runtime.history_note:
            self.get_logger().warn(self.runtime.history_note)
        self.follow = bool(g("follow_episode_instruction"))
        self.on_frames = bool(g("decide_on_frames"))
        self.last_frame_decision = -float("inf")
        self.episode_id = ""
        self.pub = self.create_publisher(HighLevelCommand, "/high_level_command", 10)
        self.create_subscription(Image, "/camera/image_raw", self.on_image, qos_profile_sensor_data)
        self.create_subscription(String, "/instruction", self.on_instruction, 10)
        if self.runtime.ego_motion:   # a policy that reads its own motion (GermConfig.ego_motion)
            self.create_subscription(Odometry, "/odom", self.on_odom, qos_profile_sensor_data)
        self.create_subscription(EpisodeStatus, "/episode/status", self.on_status, 10)
        self.create_timer(self.period, self.on_timer)
        self.get_logger().info(f"GeRM policy ready ({g('checkpoint') or 'given model'}), {g('rate_hz')} Hz")

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def on_image(self, msg: Image) -> None:
        error = self.runtime.add_image(msg.width, msg.height, msg.encoding, msg.step, msg.data, self.now_s())
        if error:
            self.get_logger().error(f"camera frame refused: {error}", throttle_duration_sec=2.0)
        elif self.on_frames and self.runtime.frame_due(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9):
            self.last_frame_decision = self.now_s()
            self.publish_decision()

    def on_odom(self, msg: Odometry) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        error = self.runtime.add_odometry(p.x, p.y, yaw_from_quaternion(q.x, q.y, q.z, q.w), self.now_s())
        if error:
            self.get_logger().error(f"odometry refused: {error}", throttle_duration_sec=2.0)

    def on_instruction(self, msg: String) -> None:
        error = self.runtime.set_instruction(msg.data)
        if error:
            self.get_logger().warn(error)
        else:
            self.get_logger().info(f"instruction: {msg.data!r}")

    def on_status(self, msg: EpisodeStatus) -> None:
        if msg.state == EpisodeStatus.RUNNING and msg.episode_id != self.episode_id:
            self.episode_id = msg.episode_id
            # A new episode starts afresh even with the last one's instruction: a new history,
            # and no longer standing because the last episode ended.
            if self.follow and msg.instruction:
                self.runtime.set_instruction(msg.instruction)
        elif msg.state in DONE_STATES and msg.episode_id == self.episode_id and not self.runtime.episode_over:
            self.runtime.end_episode()
            self.get_logger().info(f"episode {msg.episode_id} ended ({msg.detail}); standing")

    def on_timer(self) -> None:
        # With decide_on_frames the timer only fills in, at its full rate, while frames do not
        # come (none yet, stale, malformed): the command stream keeps going and ends in a stand.
        if self.on_frames and self.now_s() - self.last_frame_decision < 1.5 * self.period:
            return
        self.publish_decision()

    def publish_decision(self) -> None:
        try:
            vec = self.runtime.decide(self.now_s())
        except Exception as err:   # never let a model error leave the robot running on
            self.get_logger().error(f"policy failed: {err}; standing", throttle_duration_sec=2.0)
            vec = cs.stand()
        if self.runtime.last_reason:
            self.get_logger().info(f"standing: {self.runtime.last_reason}", throttle_duration_sec=5.0)
        msg = cs.from_vector(vec, HighLevelCommand())
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub.publish(msg)


def main(args=None):
    rclpy.init(args=args)
    node = PolicyNode()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
