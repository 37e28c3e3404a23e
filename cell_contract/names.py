"""Topic, service and frame names of the cell (see msgs_doc/ and docs/architecture.md).

Every name is relative, so one cell runs under a namespace (`--ros-args -r __ns:=/cell_3` publishes
/cell_3/camera/color/image_raw, /cell_3/clock, ...) and many cells share one DDS domain; in the root
namespace they resolve to the names of a single cell (/camera/color/image_raw, /clock, ...).
Frames are the same in every cell: each cell's TF tree travels on its own <namespace>/tf.
`absolute(name, namespace)` gives the resolved name, for tools that see topics from outside the cell
(bags, monitors, a learner serving several cells).
"""

# The sim's node name: a learner tells a restarted sim from its killed predecessor by the new command
# subscription of a node of this name (a recorder or monitor listening to the commands is not a sim).
SIM_NODE = "grasp_sim_node"

WORLD_FRAME = "world"
CAMERA_OPTICAL_FRAME = "camera_color_optical_frame"

# Each sim publishes its own clock under its namespace (N sims cannot share one /clock). The nodes run their
# timers on wall time and read sim time from message stamps; a node that wants use_sim_time in a namespaced
# cell remaps /clock:=<namespace>/clock (clock_remap), as the launcher does.
CLOCK = "clock"
COLOR_IMAGE = "camera/color/image_raw"
DEPTH_IMAGE = "camera/depth/image_raw"
COLOR_CAMERA_INFO = "camera/color/camera_info"
DEPTH_CAMERA_INFO = "camera/depth/camera_info"
CAMERA_POSE = "camera/pose"
JOINT_STATES = "joint_states"
SCENE = "grasp_cell/scene"
GRASP_COMMAND = "grasp_cell/cmd/grasp"
PUSH_COMMAND = "grasp_cell/cmd/push"
OUTCOME = "grasp_cell/outcome"
# The same outcome typed (grasp_cell_interfaces/msg/ActionOutcome): the sim's and an external executor's
ACTION_OUTCOME = "grasp_cell/action_outcome"
TARGET_SHAPE = "grasp_cell/target_shape"  # the target in force, latched ('' = untargeted)
RESET_SCENE_SERVICE = "grasp_cell/reset_scene"
# image_transport's names: the raw topic plus the transport's suffix.
COLOR_IMAGE_COMPRESSED = COLOR_IMAGE + "/compressed"
DEPTH_IMAGE_COMPRESSED = DEPTH_IMAGE + "/compressedDepth"
# The camera topics of realsense-ros (realsense2_camera 4.x, camera_namespace and camera_name both "camera",
# align_depth.enable true): depth aligned to colour, in the colour optical frame. grasp_sim_node publishes
# exactly these with camera_layout realsense; heightmap_node reads them through REALSENSE_REMAPS.
REALSENSE_COLOR_IMAGE = "camera/camera/color/image_raw"
REALSENSE_COLOR_CAMERA_INFO = "camera/camera/color/camera_info"
REALSENSE_DEPTH_IMAGE = "camera/camera/aligned_depth_to_color/image_raw"
REALSENSE_DEPTH_CAMERA_INFO = "camera/camera/aligned_depth_to_color/camera_info"
# layout -> (colour image, depth image, colour camera_info, depth camera_info)
CAMERA_LAYOUTS = {
    "cell": (COLOR_IMAGE, DEPTH_IMAGE, COLOR_CAMERA_INFO, DEPTH_CAMERA_INFO),
    "realsense": (REALSENSE_COLOR_IMAGE, REALSENSE_DEPTH_IMAGE, REALSENSE_COLOR_CAMERA_INFO, REALSENSE_DEPTH_CAMERA_INFO),
}


def camera_remaps(layout: str) -> list[str]:
    """ROS arguments that point heightmap_node's camera subscriptions at `layout`'s topics."""
    rules = zip(CAMERA_LAYOUTS["cell"][:3], CAMERA_LAYOUTS[layout][:3])
    return [arg for cell, other in rules if cell != other for arg in ("-r", f"{cell}:={other}")]


# As tf2 and robot_state_publisher name them.
TF = "tf"
TF_STATIC = "tf_static"
ROBOT_DESCRIPTION = "robot_description"

HEIGHTMAP_COLOR = "heightmap/color"
HEIGHTMAP_DEPTH = "heightmap/depth"
HEIGHTMAP_METADATA = "heightmap/metadata"
HEIGHTMAP_STATUS = "heightmap_node/status"  # the heightmap node's ~/status
POINT_CLOUD = "camera/points"

Q_MAP = "policy/q_map"
# 32FC3 on the heightmap grid: the grasp and push Q maps each at their best rotation, and the chosen primitive's at
# the chosen rotation (channel order Q_MAPS_LAYERS); NaN where a head was not computed
Q_MAPS = "policy/q_maps"
Q_MAPS_LAYERS = ("grasp_best_rotation", "push_best_rotation", "chosen_rotation")
POLICY_METRICS = "policy/metrics"
# The policy's ranked actions for a state (grasp_cell_interfaces/srv/GetActionCandidates)
GET_ACTION_CANDIDATES = "policy/get_action_candidates"

PRIMITIVES = ("grasp", "push")

# Topics published TRANSIENT_LOCAL (latched): late joiners get the last value.
LATCHED_TOPICS = frozenset({CAMERA_POSE, SCENE, HEIGHTMAP_METADATA, TARGET_SHAPE, TF_STATIC, ROBOT_DESCRIPTION})

# ROS 2 type of every topic the cell publishes (for recorders and tools that need the name).
TOPIC_TYPES = {
    CLOCK: "rosgraph_msgs/msg/Clock",
    COLOR_IMAGE: "sensor_msgs/msg/Image",
    DEPTH_IMAGE: "sensor_msgs/msg/Image",
    COLOR_CAMERA_INFO: "sensor_msgs/msg/CameraInfo",
    DEPTH_CAMERA_INFO: "sensor_msgs/msg/CameraInfo",
    CAMERA_POSE: "geometry_msgs/msg/PoseStamped",
    JOINT_STATES: "sensor_msgs/msg/JointState",
    SCENE: "visualization_msgs/msg/MarkerArray",
    GRASP_COMMAND: "geometry_msgs/msg/PoseStamped",
    PUSH_COMMAND: "geometry_msgs/msg/PoseStamped",
    OUTCOME: "diagnostic_msgs/msg/DiagnosticArray",
    ACTION_OUTCOME: "grasp_cell_interfaces/msg/ActionOutcome",
    TARGET_SHAPE: "std_msgs/msg/String",
    COLOR_IMAGE_COMPRESSED: "sensor_msgs/msg/CompressedImage",
    REALSENSE_COLOR_IMAGE: "sensor_msgs/msg/Image",
    REALSENSE_DEPTH_IMAGE: "sensor_msgs/msg/Image",
    REALSENSE_COLOR_CAMERA_INFO: "sensor_msgs/msg/CameraInfo",
    REALSENSE_DEPTH_CAMERA_INFO: "sensor_msgs/msg/CameraInfo",
    DEPTH_IMAGE_COMPRESSED: "sensor_msgs/msg/CompressedImage",
    TF: "tf2_msgs/msg/TFMessage",
    TF_STATIC: "tf2_msgs/msg/TFMessage",
    ROBOT_DESCRIPTION: "std_msgs/msg/String",
    HEIGHTMAP_COLOR: "sensor_msgs/msg/Image",
    HEIGHTMAP_DEPTH: "sensor_msgs/msg/Image",
    HEIGHTMAP_METADATA: "nav_msgs/msg/MapMetaData",
    POINT_CLOUD: "sensor_msgs/msg/PointCloud2",
    Q_MAP: "sensor_msgs/msg/Image",
    Q_MAPS: "sensor_msgs/msg/Image",
    POLICY_METRICS: "diagnostic_msgs/msg/DiagnosticArray",
}


def namespace_of(name: str) -> str:
    """'cell_3', '/cell_3/' or '/cell_3' -> '/cell_3'; '' or '/' -> '' (the root namespace)."""
    name = name.strip().strip("/")
    if not name:
        return ""
    for part in name.split("/"):
        if not part or not (part[0].isalpha() or part[0] == "_") or not all(c.isalnum() or c == "_" for c in part):
            raise ValueError(f"{name!r} is not a ROS namespace (letters, digits, '_', not starting with a digit)")
    return "/" + name


def absolute(name: str, namespace: str = "") -> str:
    """The fully qualified name of the cell's relative `name` in `namespace` ('' = the root)."""
    return f"{namespace_of(namespace)}/{name.lstrip('/')}"


def clock_remap(namespace: str) -> list[str]:
    """ROS arguments that point a use_sim_time node at its own cell's clock."""
    ns = namespace_of(namespace)
    return ["-r", f"/clock:={ns}/clock"] if ns else []


def cell_namespaces(cells) -> list[str]:
    """The learner's `cells`: a count ('2' -> /cell_0, /cell_1) or namespaces ('a,b', 'a b', ['a', 'b'])."""
    if isinstance(cells, int) or (isinstance(cells, str) and cells.strip().isdigit()):
        return [f"/cell_{k}" for k in range(int(cells))]
    items = cells.replace(",", " ").split() if isinstance(cells, str) else list(cells)
    spaces = [namespace_of(item) for item in items if str(item).strip()]
    if len(set(spaces)) != len(spaces):
        raise ValueError(f"cells {items} name a namespace twice")
    if "" in spaces:
        raise ValueError("a fleet's cells need their own namespaces (the root namespace is the single cell's)")
    return spaces


def cell_label(namespace: str) -> str:
    """'/cell_3' -> 'cell_3': the `cell` column of a fleet's tables."""
    return namespace_of(namespace).lstrip("/")


# In a run directory: what the policy's learner thread reached (its replay ratio, backlog), written at shutdown by
# policy_node and read into summary.json by `grasp_cell run`.
LEARNER_FILE = "learner.json"
