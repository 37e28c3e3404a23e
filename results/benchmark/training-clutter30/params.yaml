# Fine-tuning the shipped network on 30-block clutter, the test's density (the test's scenes are seeds 1000
# and 1001; this run trains on seed 7, and the choice between this network and the one before it is made on
# validation scenes of seed 2000, never on the test's). Chosen before the run: start from models/default,
# exploration from 0.1 (the network already grasps), prioritized replay as before, a scene reset after 10
# failed actions in a row as in the test protocol.
/**/grasp_sim_node:
  ros__parameters:
    num_objects: 30
    object_set: blocks
    camera_rate: 0.5
    max_failed_actions: 10
/**/policy_node:
  ros__parameters:
    init_checkpoint: default
    replay: prioritized
    epsilon_start: 0.1
