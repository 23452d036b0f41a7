"""sim_node: the MuJoCo Go1 as a ROS 2 node.

Publishes /camera/image_raw (10 Hz), /odom and /joint_states (100 Hz),
/clock (every step) and /episode/status; takes /joint_targets, /instruction
and the /sim/reset_episode service.  The physics, scenes and episode logic
live in SimSession and quard_sim.tasks; this file only adapts them.
"""
from __future__ import annotations

import signal
import time

import rclpy
import rclpy.signals
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, JointState
from nav_msgs.msg import Odometry
from std_msgs.msg import String

from quard_msgs.msg import EpisodeStatus, HighLevelCommand, JointTargets
from quard_msgs.srv import ResetEpisode
from quard_sim import privileged, ros_convert
from quard_sim.sim_session import SimConfig, SimSession
from quard_sim.video import VideoWriter, side_by_side
from quard_sim.world import World


class SimNode(Node):
    def __init__(self):
        super().__init__("sim")
        p = self.declare_parameter
        p("rtf", 1.0)                 # real-time factor; 0 = as fast as possible
        p("image_width", 128)
        p("image_height", 128)
        p("camera_hz", 10.0)
        p("odom_hz", 100.0)          # locomotion_node ticks on each state: keep it at its control rate
        p("family", "")              # start an episode of this family at launch ("" = empty world)
        p("seed", 0)
        p("instruction", "")
        p("source", "eval")          # written into EpisodeStatus (demo | auto | eval)
        p("split", "seen")           # objects and phrasings of new scenes: seen | unseen (held out of training)
        p("video_path", "")          # MP4 of head camera + chase view
        p("lockstep", True)          # wait for a lagging controller instead of running away from it
        p("wait_for_nodes", "")      # comma-separated node names to wait for before the first step
        p("wait_for_nodes_s", 30.0)  # ... at most this long
        g = lambda n: self.get_parameter(n).value  # noqa: E731
        self.rtf = float(g("rtf"))
        self.source = g("source")
        cfg = SimConfig(image_size=(int(g("image_height")), int(g("image_width"))),
                        camera_hz=float(g("camera_hz")), odom_hz=float(g("odom_hz")), split=str(g("split")))
        if not g("lockstep"):
            cfg.lockstep_lag_s = 0.0
        self.session = SimSession(cfg)
        self.seed = int(g("seed"))
        self.wait_for = [n.strip() for n in str(g("wait_for_nodes")).split(",") if n.strip()]
        self.wait_for_s = float(g("wait_for_nodes_s"))

        self.pub_clock = self.create_publisher(Clock, "/clock", 10)
        self.pub_image = self.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
        self.pub_odom = self.create_publisher(Odometry, "/odom", qos_profile_sensor_data)
        self.pub_joints = self.create_publisher(JointState, "/joint_states", qos_profile_sensor_data)
        self.pub_status = self.create_publisher(EpisodeStatus, "/episode/status", 10)
        self.pub_task = self.create_publisher(String, "/sim/task_state", 10)   # privileged: expert only
        self.create_subscription(JointTargets, "/joint_targets", self.on_targets, 10)
        self.create_subscription(HighLevelCommand, "/high_level_command",
                                 lambda m: self.session.set_terminate(m.terminate >= 0.5), 10)
        self.create_subscription(String, "/instruction", self.on_instruction, 10)
        self.create_service(ResetEpisode, "/sim/reset_episode", self.on_reset)

        self.video = None
        if g("video_path"):
            self.video = VideoWriter(g("video_path"), fps=cfg.camera_hz)
        if g("family") or g("instruction"):
            self.start_episode(family=g("family"), seed=self.seed, instruction=g("instruction"))
        self.get_logger().info(f"Go1 simulator up: {cfg.image_size[1]}x{cfg.image_size[0]} camera at "
                               f"{cfg.camera_hz:g} Hz, rtf {'max' if self.rtf <= 0 else self.rtf}")

    # ----------------------------------------------------------- callbacks
    def on_targets(self, msg: JointTargets) -> None:
        q = msg.position
        if msg.name and list(msg.name) != list(World.JOINT_NAMES):
            index = {n: i for i, n in enumerate(msg.name)}
            try:
                q = [msg.position[index[n]] for n in World.JOINT_NAMES]
            except (KeyError, IndexError):
                self.get_logger().error("joint targets with unknown joint names ignored", throttle_duration_sec=2.0)
                return
        error = self.session.set_joint_targets(q, msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
        if error:
            self.get_logger().error(f"{error}; holding the stand pose", throttle_duration_sec=2.0)

    def start_episode(self, family: str = "", seed: int = 0, target: str = "", instruction: str = "",
                      gait: str = "") -> str | None:
        """Start an episode; returns an error message instead of raising (old episode kept)."""
        try:
            report = self.session.start(family=family, seed=seed, target=target, instruction=instruction, gait=gait)
        except ValueError as err:   # InstructionError is a ValueError
            self.get_logger().error(f"cannot start episode: {err}")
            return str(err)
        self.get_logger().info(f"episode {report.episode_id}: {report.instruction!r}")
        self.publish_status()
        return None

    def on_instruction(self, msg: String) -> None:
        """A new instruction starts a new episode (current family unless it names another)."""
        self.seed += 1
        self.start_episode(seed=self.seed, instruction=msg.data)

    def on_reset(self, req: ResetEpisode.Request, res: ResetEpisode.Response) -> ResetEpisode.Response:
        self.seed = int(req.seed)
        error = self.start_episode(family=req.family, seed=req.seed, target=req.target, instruction=req.instruction,
                                   gait=req.gait)
        res.success, res.message = error is None, error or "episode started"
        r = self.session.report
        res.episode_id, res.instruction = (r.episode_id, r.instruction) if error is None else ("", "")
        return res

    def publish_status(self) -> None:
        r = self.session.report
        msg = EpisodeStatus(episode_id=r.episode_id, family=r.family, instruction=r.instruction, seed=r.seed,
                            state=int(r.status), reward=float(r.reward), elapsed=float(r.elapsed),
                            source=self.source, detail=r.detail)
        msg.header.stamp = ros_convert.stamp(self.session.time)
        self.pub_status.publish(msg)

    # ----------------------------------------------------------- stepping
    def wait_for_graph(self, executor, settle_s: float = 1.0) -> None:
        """Hold the physics until the nodes named in ``wait_for_nodes`` are up.

        A launch-time episode starts at once; a controller or recorder that came up late
        (a loaded machine) would miss its start, and lockstep gives up on a silent
        controller after 0.5 s, so the robot would fall or the bag lack its first commands.
        ``settle_s`` after the last node appears lets its topics connect too."""
        if not self.wait_for:
            return
        end = time.monotonic() + self.wait_for_s
        missing = self.wait_for
        while rclpy.ok() and time.monotonic() < end:
            missing = sorted(set(self.wait_for) - set(self.get_node_names()))
            if not missing:
                break
            executor.spin_once(timeout_sec=0.05)
        if missing:
            self.get_logger().warning(f"starting without {', '.join(missing)}: not up after {self.wait_for_s:g} s")
            return
        settle = time.monotonic() + settle_s
        while rclpy.ok() and time.monotonic() < settle:
            executor.spin_once(timeout_sec=0.05)

    def step_once(self) -> None:
        s = self.session
        due = s.step()
        t = s.time
        self.pub_clock.publish(Clock(clock=ros_convert.stamp(t)))
        if due.odom:
            w = s.world
            self.pub_odom.publish(ros_convert.odom_msg(w.base_state(), t))
            self.pub_joints.publish(ros_convert.joint_state_msg(World.JOINT_NAMES, w.joint_pos(), w.joint_vel(), t))
        if due.image:
            rgb = s.world.render("head")
            self.pub_image.publish(ros_convert.image_msg(rgb, t))
            if self.video is not None:
                self.video.add(side_by_side(rgb, s.world.render("chase", (240, 320))))
        if due.judged:
            self.pub_task.publish(String(data=privileged.encode(s.report.episode_id, s.episode.scene, s.last_state)))
        if due.status:
            self.publish_status()

    def close(self) -> None:
        if self.video is not None:
            self.video.close()
            self.get_logger().info(f"video written: {self.video.path}")
            self.video = None
        self.session.close()


def run(node: SimNode) -> None:
    """Step the physics, serving callbacks in between; pace to the real-time factor."""
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    node.wait_for_graph(executor)
    wall0, sim0 = time.monotonic(), node.session.time
    waited_since = None
    while rclpy.ok():
        executor.spin_once(timeout_sec=0.0)
        if node.session.controller_lagging():
            # Lockstep: let the controller catch up, but never wait forever for a dead one.
            waited_since = waited_since or time.monotonic()
            if time.monotonic() - waited_since < 0.5:
                executor.spin_once(timeout_sec=0.002)
                continue
        if waited_since is not None:   # don't make up the waited time afterwards
            wall0 += time.monotonic() - waited_since
            waited_since = None
        node.step_once()
        if node.rtf > 0:
            ahead = (node.session.time - sim0) / node.rtf - (time.monotonic() - wall0)
            if ahead > 0.002:
                executor.spin_once(timeout_sec=ahead)
                # spin_once returns early on a callback: sleep the rest
                rest = (node.session.time - sim0) / node.rtf - (time.monotonic() - wall0)
                if rest > 0:
                    time.sleep(rest)


def _interrupt(*_):
    raise KeyboardInterrupt


def main(args=None):
    # Our own loop, so our own signal handling: SIGINT/SIGTERM end the loop
    # between two steps and the video is closed properly.
    rclpy.init(args=args, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    node = SimNode()
    try:
        run(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.close()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
