"""policy_node: the learning half of the cell (after Zeng et al. 2018, visual pushing and grasping).

The science lives in ROS-free modules that a test, a notebook or the Gymnasium env can import:

- `network`  pixel-wise Q networks over 16 rotations (push and grasp heads): what they share, and the
             rotated-input networks (`narrow`, the default); `shared_trunk`, its trunk run once per state;
             `precision` the device and the convolutions' arithmetic
- `state`    the observation (colour + depth heightmaps, optional target mask) and its compression
- `replay`   replay memory persisted to disk, and the sampling strategies (none, uniform,
             prioritized, tail, tail_prioritized)
- `rewards`  rewards, change detection and the DQN label
- `agent`    the DQN agent and its config, in three parts: `acting` (epsilon-greedy decisions), `learning`
             (Huber updates on the executed pixel), `checkpoint` (checkpoints and models)
- `loop`     the online loop of a cell; `learner` the thread that trains beside it
- `first_decision` a cell's first decision held until its Q-map listeners listen (a viewer)
- `geometry` action (primitive, rotation, row, col) <-> world pose
- `serving`  the service's core: requests checked, actions ranked, served candidates' outcomes learnt from
- `bench`    decision / update timings for `grasp_cell bench`

`node.py` is the thin ROS 2 layer, with `cell_port` (a cell's topics) and `service_port` (the service's messages)
beside it: the modules that import ROS.
"""
