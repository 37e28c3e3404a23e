"""Launch the whole cell on a full ROS 2 install: `ros2 launch grasp_cell grasp_cell.launch.py`.

A fleet's cell on its own host: `ros2 launch grasp_cell grasp_cell.launch.py namespace:=/cell_1 policy:=false`
(its sim and heightmap node under /cell_1, its clock on /cell_1/clock); the learner, on any host:
`ros2 run grasp_cell policy_node --ros-args -p cells:=2` (docs/fleet.md). The pip wheels carry no `launch`
package; there, use `grasp_cell run` (same nodes, same YAML; `--role cell --cell-index 1` for the same cell).
Driven by an external executor, as a real cell is: `executor:=true` starts cell_executor and policy_node with
`drive_cell: false` (`grasp_cell run --executor external`; docs/real-cell.md).
"""

try:
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
    from launch.conditions import IfCondition
    from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
    from launch_ros.actions import Node
    from launch_ros.substitutions import FindPackageShare
except ImportError as error:  # pragma: no cover - only on installs without launch
    raise ImportError("this launch file needs a full ROS 2 install (launch, launch_ros); "
                      "with the pip wheels run `grasp_cell run` instead") from error


def generate_launch_description():
    share = FindPackageShare("grasp_cell")
    params = LaunchConfiguration("params")
    use_sim_time = LaunchConfiguration("use_sim_time")
    namespace = LaunchConfiguration("namespace")
    # each cell's sim publishes its clock under its namespace (cell_contract.names.clock_remap): the nodes that
    # read sim time listen there; in the root namespace this maps /clock to itself
    clock = [("/clock", [namespace, "/clock"])]
    policy, executor = LaunchConfiguration("policy"), LaunchConfiguration("executor")

    def policy_when(driven_externally: bool):
        return IfCondition(PythonExpression(["'", policy, "' == 'true' and ('", executor, "' == 'true') == ",
                                             str(driven_externally)]))

    return LaunchDescription([
        DeclareLaunchArgument("params", default_value=PathJoinSubstitution([share, "config", "grasp_cell.yaml"])),
        DeclareLaunchArgument("use_sim_time", default_value="true"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="the cell's ROS namespace with its leading slash, e.g. /cell_1 ('' = one cell)"),
        DeclareLaunchArgument("policy", default_value="true",
                              description="start policy_node beside the cell (false: a fleet's cell, its learner elsewhere)"),
        DeclareLaunchArgument("executor", default_value="false",
                              description="true: cell_executor drives the cell through the policy's service "
                              "(policy_node with drive_cell false), as a real cell's executor would"),
        SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE",
                               PathJoinSubstitution([share, "config", "fastdds_shm.xml"])),
        # The sim is the clock's source: its own timers run on wall time, never use_sim_time.
        Node(package="grasp_cell", executable="grasp_sim_node", name="grasp_sim_node", namespace=namespace,
             output="screen", parameters=[params]),
        Node(package="grasp_cell", executable="heightmap_node", name="heightmap_node", namespace=namespace,
             output="screen", parameters=[params, {"use_sim_time": use_sim_time}], remappings=clock),
        Node(package="grasp_cell", executable="policy_node", name="policy_node", namespace=namespace,
             output="screen", parameters=[params, {"use_sim_time": use_sim_time}], remappings=clock,
             condition=policy_when(driven_externally=False)),
        Node(package="grasp_cell", executable="policy_node", name="policy_node", namespace=namespace,
             output="screen", parameters=[params, {"use_sim_time": use_sim_time, "drive_cell": False}],
             remappings=clock, condition=policy_when(driven_externally=True)),
        # its time-outs and back-off run on wall time, as the sim's timers do: no use_sim_time
        Node(package="grasp_cell", executable="cell_executor", name="cell_executor", namespace=namespace,
             output="screen", parameters=[params], condition=IfCondition(executor)),
    ])
