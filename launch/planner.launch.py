"""ros2 launch vi_planner planner.launch.py [namespace:=robot1] [params_file:=...]

Thin on purpose: the node needs nothing the launch file does, it only loads
config/planner.yaml (every parameter with its default) into vi_planner_node, in the
namespace given (default: none, so the node is /vi_planner).  One planner per robot:
``namespace:=robot1`` gives /robot1/vi_planner with /robot1/vi_planner/plan, and its
relative odometry topic becomes /robot1/odom.  The parameters file's ``/**/vi_planner``
key applies in any namespace.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("vi_planner"), "config", "planner.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of the node, e.g. robot1 (default: none)"),
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="parameters for vi_planner_node"),
        Node(
            package="vi_planner",
            executable="vi_planner_node",
            name="vi_planner",
            namespace=LaunchConfiguration("namespace"),
            parameters=[LaunchConfiguration("params_file")],
            output="screen",
        ),
    ])
