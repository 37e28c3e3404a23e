"""Launch the whole cell on a full ROS 2 install: `ros2 launch grasp_cell grasp_cell.launch.py`.

The pip wheels carry no `launch` package; there, use `grasp_cell run` (same nodes, same YAML).
"""

try:
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
    from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
    from launch_ros.actions import Node
    from launch_ros.substitutions import FindPackageShare
except ImportError as error:  # pragma: no cover - only on installs without launch
    raise ImportError("this launch file needs a full ROS 2 install (launch, launch_ros); "
                      "with the pip wheels run `grasp_cell run` instead") from error

NODES = ("grasp_sim_node", "heightmap_node", "policy_node")


def generate_launch_description():
    share = FindPackageShare("grasp_cell")
    params = LaunchConfiguration("params")
    use_sim_time = LaunchConfiguration("use_sim_time")
    return LaunchDescription([
        DeclareLaunchArgument("params", default_value=PathJoinSubstitution([share, "config", "grasp_cell.yaml"])),
        DeclareLaunchArgument("use_sim_time", default_value="true"),
        SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE",
                               PathJoinSubstitution([share, "config", "fastdds_shm.xml"])),
        # The sim is the clock's source: its own timers run on wall time, never use_sim_time.
        Node(package="grasp_cell", executable="grasp_sim_node", name="grasp_sim_node", output="screen",
             parameters=[params]),
        *[
            Node(package="grasp_cell", executable=name, name=name, output="screen",
                 parameters=[params, {"use_sim_time": use_sim_time}])
            for name in NODES[1:]
        ],
    ])
