# Hindsight relabelling off; everything else as the shipped targeted network's training.
/**/policy_node:
  ros__parameters:
    hindsight: false
