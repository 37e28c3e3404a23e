# The fleet soak's nodes at a lighter load: a 160x120 camera and a 4 mm heightmap grid (112x112) instead of
# 640x480 and 2 mm, so the 10 000-attempt soak fits in fewer machine hours. Every code path of the full-size
# cell runs (pushes and grasps, kills mid-primitive, restarts, checkpoints, a replay memory that fills).
/**:
  ros__parameters:
    resolution: 0.004
/**/grasp_sim_node:
  ros__parameters:
    camera_width: 160
    camera_height: 120
