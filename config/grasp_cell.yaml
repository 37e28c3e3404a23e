# Parameters of the whole cell, for `grasp_cell run --params config/grasp_cell.yaml`,
# `ros2 launch grasp_cell grasp_cell.launch.py params:=...` and `--ros-args --params-file`.
# Values here are the defaults; edit a copy. Every parameter is documented in msgs_doc/.
# Node keys match in any namespace (/**/grasp_sim_node), so the cells of a fleet (/cell_0, ...) take them too.
/**:
  ros__parameters:
    # One workspace for every node (metres, world frame, half-open intervals).
    workspace_x_min: 0.276
    workspace_x_max: 0.724
    workspace_y_min: -0.224
    workspace_y_max: 0.224
    workspace_z_min: -0.0001
    workspace_z_max: 0.4

/**/grasp_sim_node:
  ros__parameters:
    seed: 0
    num_objects: 8
    object_set: blocks       # blocks | irregular | blocks_irregular | train | novel | mixed
    scene_file: ""           # "" = drop num_objects of object_set; else a scene file (msgs_doc/grasp_sim_node.md)
    novelty_after: 0         # grasp attempts before switching to novelty_set (0 = never)
    novelty_set: blocks_irregular
    target_shape: ""         # "" = untargeted; a shape of cell_contract/shapes.py SHAPES
    max_failures: 10
    max_failed_actions: 0    # consecutive failed grasps or pushes before a reset (0 = off)
    max_scene_actions: 0     # executed actions per scene before a reset (0 = off)
    real_time_factor: 0.0    # 0 = as fast as possible, 1 = wall-clock pace
    camera_rate: 1.0         # idle frames per wall second
    camera_width: 640
    camera_height: 480
    camera_fov_deg: 45.0
    camera_layout: cell      # cell | realsense (realsense-ros' topics, bgr8 + 16UC1 mm, pose only in /tf_static)

/**/heightmap_node:
  ros__parameters:
    resolution: 0.002
    cloud_workspace_only: false
    camera_pose_source: tf   # tf (world_frame -> camera frame in /tf, /tf_static) | topic (/camera/pose)
    world_frame: world
    camera_frame: ""         # "" = the depth image's frame_id
    max_transform_age: 0.5   # seconds a moving transform's nearest sample may be from a frame's stamp

/**/policy_node:
  ros__parameters:
    seed: 0
    replay: tail             # none | uniform | prioritized | tail | tail_prioritized
    tail_length: 64
    tail_fraction: 0.5
    batch_size: 8
    gamma: 0.5
    lr: 0.0003
    epsilon_start: 0.5
    epsilon_end: 0.05
    epsilon_decay_steps: 400.0
    checkpoint_every: 50
    device: auto             # auto = CUDA when available
    eval: false
    target_shape: ""         # targeted reward (+1 target / -1 other); the sim's target_shape wins when it has one
    identifier: ""           # shape identifier file (grasp_cell identify): 5-channel network with the target mask

/**/cell_executor:
  ros__parameters:
    max_height: 0.3          # the highest z a primitive may be commanded at (metres in world)
    allowed_primitives: grasp,push
    world_frame: world
    top_k: 3                 # candidates asked for; the first within the limits is executed
    report_refusals: true    # refused candidates reported as rejected ActionOutcomes (the policy learns them)
    service_timeout: 30.0
    outcome_timeout: 120.0
    state_timeout: 10.0
    backoff_initial: 0.5
    backoff_max: 5.0
