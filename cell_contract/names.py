"""Topic, service and frame names of the cell (see msgs_doc/ and DESIGN.md)."""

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
RESET_SCENE_SERVICE = "/grasp_cell/reset_scene"

HEIGHTMAP_COLOR = "/heightmap/color"
HEIGHTMAP_DEPTH = "/heightmap/depth"
HEIGHTMAP_METADATA = "/heightmap/metadata"
POINT_CLOUD = "/camera/points"

Q_MAP = "/policy/q_map"
POLICY_METRICS = "/policy/metrics"

PRIMITIVES = ("grasp", "push")
