# The shared-trunk network (policy_node/shared_trunk.py), fp32 pinned.
/**/policy_node:
  ros__parameters:
    network: shared
    precision: fp32
