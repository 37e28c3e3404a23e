# What an executor did with one grasp or push command and what came of it. The grasp cell's sim publishes one
# for each command it executes or rejects; an external executor publishes one after each candidate it executes.
# A learning policy learns from it: (the state the command was chosen on, the action, the reward, the first
# heightmap stamped at or after header.stamp).

# stamp: when the scene settled after the action (for a rejection: when it was rejected); frame_id "world"
std_msgs/Header header

# "grasp" or "push"
string primitive

# The pose executed, as it was commanded (world frame): its header.stamp is the stamp of the state it was chosen on
geometry_msgs/PoseStamped command

# false: rejected (out of the workspace, NaN, a foreign frame, busy, a safety limit), message says why
bool executed
string message

# grasp: an object was held at the top of the lift; push: an object moved
bool success

# The object held (else lifted) by a grasp or moved most by a push; -1 and "" for none or unknown
int32 object_id
string object_shape
# grasp: every lifted object's shape, object_shape first
string[] lifted_shapes
# grasp: more than one object came up
bool double_lift

# Targeted mode: the target in force ("" = untargeted) and whether the lifted object had that shape
string target_shape
bool target_hit

# Grasp attempts executed so far (pushes do not count)
uint32 attempt
# Objects left, removed by this action, and on the table when this action began (-1 = unknown)
int32 objects_remaining
int32 objects_removed
int32 scene_objects

# The scene was reset after this action, and why: cleared, failures, action_cap, targets_gone, novelty
bool scene_reset
string reset_reason
