"""sim_node + locomotion_node + a test publisher drive the robot forward."""
import math
import time

from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock

from germ_policy.launcher import Graph, NodeSpec
from low_level_ctrl import command_space as cs
from low_level_ctrl.locomotion import Locomotion
from quard_msgs.msg import HighLevelCommand
from quard_msgs.srv import ResetEpisode
from quard_sim.robot_loop import RobotLoop
from quard_sim.tasks.episode import Episode
from ros_probe_node import Probe


def sim_seconds(probe) -> float:
    c = probe.latest("/clock")
    return c.clock.sec + c.clock.nanosec * 1e-9 if c else 0.0


def test_robot_walks_one_metre_forward_in_five_sim_seconds(ros, tmp_path):
    nodes = [NodeSpec("quard_sim", "sim_node", {"rtf": 1.0}, "sim"),
             NodeSpec("low_level_ctrl", "locomotion_node", {"use_sim_time": True}, "locomotion")]
    with Graph(nodes, log_dir=tmp_path) as graph:
        probe = Probe("walk_probe")
        probe.listen("/odom", Odometry, sensor=True)
        probe.listen("/clock", Clock)
        pub = probe.create_publisher(HighLevelCommand, "/high_level_command", 10)
        assert probe.spin_until(ros, lambda: probe.latest("/odom") is not None, 30), \
            f"no odometry; logs in {tmp_path}; dead: {graph.dead()}"
        x0 = probe.latest("/odom").pose.pose.position.x
        vec = cs.STAND.copy()
        vec[cs.INDEX["vx"]] = 0.6
        start = sim_seconds(probe)
        last_pub = 0.0
        while sim_seconds(probe) - start < 5.0:
            assert not graph.dead(), graph.dead()
            if time.monotonic() - last_pub > 0.2:   # 5 Hz, like the policy
                pub.publish(cs.from_vector(vec, HighLevelCommand()))
                last_pub = time.monotonic()
            ros.spin_once(probe, timeout_sec=0.02)
        odom = probe.latest("/odom")
        dx = odom.pose.pose.position.x - x0
        assert dx >= 1.0, f"walked only {dx:.2f} m in 5 s of sim time"
        assert odom.pose.pose.position.z > 0.2, "the robot fell"
        probe.destroy_node()


def yaw_of(odom) -> float:
    o = odom.pose.pose.orientation
    return math.atan2(2 * (o.w * o.z + o.x * o.y), 1 - 2 * (o.y * o.y + o.z * o.z))


def in_process_yaw(vec, seconds: float, seed: int) -> float:
    """Yaw turned by the same controller on the same command and start, without ROS between."""
    episode = Episode()
    episode.reset("go_to", seed=seed, gait="trotting")
    world = episode.world
    loop = RobotLoop(world, Locomotion())
    loop.reset()
    turned, prev = 0.0, world.base_state().rpy[2]

    def on_control(_t):
        nonlocal turned, prev
        y = world.base_state().rpy[2]
        turned += math.remainder(y - prev, 2 * math.pi)
        prev = y

    loop.run(vec, seconds, on_control=on_control)
    episode.close()
    return turned


def test_the_graph_turns_as_fast_as_the_in_process_loop(ros, tmp_path):
    """Through the graph the controller sees the trunk state over /odom. When it ticked on a
    timer with that state up to 10 ms old, a trot turned at 20 to 100 % of the in-process
    rate depending on the phase of the two clocks, which differs per episode. The policy
    was trained on the in-process loop, so in every episode the two must agree."""
    vec = cs.STAND.copy()
    vec[cs.INDEX["wz"]] = 0.9
    seconds, seeds = 2.0, (11, 12, 13, 14)
    nodes = [NodeSpec("quard_sim", "sim_node", {"rtf": 1.0}, "sim"),
             NodeSpec("low_level_ctrl", "locomotion_node", {"use_sim_time": True}, "locomotion")]
    graph_turns = []
    with Graph(nodes, log_dir=tmp_path) as graph:
        probe = Probe("turn_probe")
        probe.listen("/odom", Odometry, sensor=True)
        probe.listen("/clock", Clock)
        pub = probe.create_publisher(HighLevelCommand, "/high_level_command", 10)
        reset = probe.create_client(ResetEpisode, "/sim/reset_episode")
        assert reset.wait_for_service(timeout_sec=30), f"no simulator; logs in {tmp_path}; dead: {graph.dead()}"
        for seed in seeds:
            future = reset.call_async(ResetEpisode.Request(family="go_to", seed=seed, gait="trotting"))
            ros.spin_until_future_complete(probe, future, timeout_sec=30)
            assert future.result() is not None and future.result().success, future.result()
            pub.publish(cs.from_vector(vec, HighLevelCommand()))
            n0 = len(probe.msgs["/odom"])
            start = last_pub = sim_seconds(probe)
            while sim_seconds(probe) - start < seconds:
                assert not graph.dead(), graph.dead()
                if sim_seconds(probe) - last_pub >= 0.2:   # 5 Hz in sim time, like the policy
                    pub.publish(cs.from_vector(vec, HighLevelCommand()))
                    last_pub = sim_seconds(probe)
                ros.spin_once(probe, timeout_sec=0.005)
            yaws = [yaw_of(m) for _, m in probe.msgs["/odom"][n0:]]
            graph_turns.append(sum(math.remainder(b - a, 2 * math.pi) for a, b in zip(yaws, yaws[1:])))
        probe.destroy_node()
    reference = [in_process_yaw(vec, seconds, seed) for seed in seeds]
    assert min(reference) > 1.0, f"in-process reference turned only {reference} rad"
    for seed, g, r in zip(seeds, graph_turns, reference):
        assert abs(g - r) <= 0.1 * r, \
            f"episode seed {seed}: the graph turned {g:.2f} rad in {seconds:g} s, the in-process loop {r:.2f} rad"
