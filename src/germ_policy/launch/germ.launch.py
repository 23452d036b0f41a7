"""The GeRM graph on a full ROS 2 Jazzy install:

    ros2 launch germ_policy germ.launch.py driver:=policy checkpoint:=/path/to/ckpt record:=bags/live

(`./germ up` starts the same processes where ros2 launch is not installed.)
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, LaunchConfigurationEquals
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description():
    checkpoint = LaunchConfiguration("checkpoint")
    record = LaunchConfiguration("record")
    sim_time = {"use_sim_time": True}
    # As `germ up` does: the sim holds its first step until the other nodes of the graph are up.
    wait_for = PythonExpression([
        "','.join(['locomotion'] + {'expert': ['expert'], 'policy': ['policy']}.get('", LaunchConfiguration("driver"),
        "', []) + (['recorder'] if '", record, "' else []))"])
    return LaunchDescription([
        DeclareLaunchArgument("driver", default_value="policy", description="policy | expert | none"),
        DeclareLaunchArgument("checkpoint", default_value="", description="policy checkpoint directory"),
        DeclareLaunchArgument("record", default_value="", description="bag folder; empty = no recorder"),
        DeclareLaunchArgument("family", default_value="go_to"),
        DeclareLaunchArgument("seed", default_value="0"),
        DeclareLaunchArgument("rtf", default_value="1.0"),
        Node(package="quard_sim", executable="sim_node", name="sim",
             parameters=[{"family": LaunchConfiguration("family"), "seed": LaunchConfiguration("seed"),
                          "rtf": LaunchConfiguration("rtf"), "wait_for_nodes": wait_for}]),
        Node(package="low_level_ctrl", executable="locomotion_node", name="locomotion", parameters=[sim_time]),
        Node(package="quard_sim", executable="expert_node", name="expert", parameters=[sim_time],
             condition=LaunchConfigurationEquals("driver", "expert")),
        Node(package="germ_policy", executable="policy_node", name="policy",
             parameters=[sim_time, {"checkpoint": checkpoint}],
             condition=LaunchConfigurationEquals("driver", "policy")),
        Node(package="germ_policy", executable="recorder_node", name="recorder",
             parameters=[sim_time, {"output_dir": record, "policy_checkpoint": checkpoint}],
             condition=IfCondition(PythonExpression(["'", record, "' != ''"]))),
    ])
