"""Starts `faultmargin node` with the package's params file (or one given):

    ros2 launch faultmargin_msgs faultmargin.launch.py
    ros2 launch faultmargin_msgs faultmargin.launch.py namespace:=/rig2 \
        params_file:=/path/to/params.yaml scene:=/path/to/scene.toml

The node is the `faultmargin` binary (not a ROS package executable), so it is started as a
process with its ROS arguments; `faultmargin` must be on PATH or named by `executable:=`."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction
from launch.substitutions import LaunchConfiguration


def _node(context):
    get = lambda name: LaunchConfiguration(name).perform(context)
    cmd = [get("executable"), "node"]
    if get("scene"):
        cmd += ["--scene", get("scene")]
    cmd += [
        "--ros-args",
        "-r", f"__ns:={get('namespace')}",
        "-r", f"__node:={get('node_name')}",
        "--params-file", get("params_file"),
        "--log-level", get("log_level"),
    ]
    return [ExecuteProcess(cmd=cmd, output="screen", name=get("node_name"))]


def generate_launch_description():
    share = get_package_share_directory("faultmargin_msgs")
    return LaunchDescription([
        DeclareLaunchArgument("executable", default_value="faultmargin"),
        DeclareLaunchArgument("namespace", default_value="/faultmargin"),
        DeclareLaunchArgument("node_name", default_value="faultmargin"),
        DeclareLaunchArgument(
            "params_file", default_value=os.path.join(share, "config", "params.yaml")
        ),
        DeclareLaunchArgument("scene", default_value=""),
        DeclareLaunchArgument("log_level", default_value="info"),
        OpaqueFunction(function=_node),
    ])
