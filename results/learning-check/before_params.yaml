# "Before" the speed work, on today's code: the whole scene rendered every frame (static_backdrop false) and
# updates on whole Q maps (windowed_update false). Everything else the speed work changed is bit for bit
# the same or within float rounding (docs/performance.md, "Learning unchanged"), and tested so.
/**/grasp_sim_node:
  ros__parameters:
    static_backdrop: false
/**/policy_node:
  ros__parameters:
    windowed_update: false
