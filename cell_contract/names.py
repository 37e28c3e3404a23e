"""Topic, service and frame names of the cell (see msgs_doc/ and docs/architecture.md)."""

WORLD_FRAME = "world"
CAMERA_OPTICAL_FRAME = "camera_color_optical_frame"

CLOCK = "/clock"
COLOR_IMAGE = "/camera/color/image_raw"
DEPTH_IMAGE = "/camera/depth/image_raw"
COLOR_CAMERA_INFO = "/camera/color/camera_info"
DEPTH_CAMERA_INFO = "/camera/depth/camera_info"
CAMERA_POSE = "/camera/pose"
JOINT_STATES = "/joint_states"
SCENE = "/grasp_cell/scene"
GRASP_COMMAND = "/grasp_cell/cmd/grasp"
PUSH_COMMAND = "/grasp_cell/cmd/push"
OUTCOME = "/grasp_cell/outcome"
TARGET_SHAPE = "/grasp_cell/target_shape"  # the target in force, latched ('' = untargeted)
RESET_SCENE_SERVICE = "/grasp_cell/reset_scene"
# image_transport's names: the raw topic plus the transport's suffix.
COLOR_IMAGE_COMPRESSED = COLOR_IMAGE + "/compressed"
DEPTH_IMAGE_COMPRESSED = DEPTH_IMAGE + "/compressedDepth"
# Relative, as tf2 and robot_state_publisher name them: a namespaced cell
# (--ros-args -r __ns:=/cell_3) publishes /cell_3/tf and so on.
TF = "tf"
TF_STATIC = "tf_static"
ROBOT_DESCRIPTION = "robot_description"

HEIGHTMAP_COLOR = "/heightmap/color"
HEIGHTMAP_DEPTH = "/heightmap/depth"
HEIGHTMAP_METADATA = "/heightmap/metadata"
POINT_CLOUD = "/camera/points"

Q_MAP = "/policy/q_map"
POLICY_METRICS = "/policy/metrics"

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
    TARGET_SHAPE: "std_msgs/msg/String",
    COLOR_IMAGE_COMPRESSED: "sensor_msgs/msg/CompressedImage",
    DEPTH_IMAGE_COMPRESSED: "sensor_msgs/msg/CompressedImage",
    TF: "tf2_msgs/msg/TFMessage",
    TF_STATIC: "tf2_msgs/msg/TFMessage",
    ROBOT_DESCRIPTION: "std_msgs/msg/String",
    HEIGHTMAP_COLOR: "sensor_msgs/msg/Image",
    HEIGHTMAP_DEPTH: "sensor_msgs/msg/Image",
    HEIGHTMAP_METADATA: "nav_msgs/msg/MapMetaData",
    POINT_CLOUD: "sensor_msgs/msg/PointCloud2",
    Q_MAP: "sensor_msgs/msg/Image",
    POLICY_METRICS: "diagnostic_msgs/msg/DiagnosticArray",
}
