# One action the policy ranks for a state: a grasp or a push, where and at which yaw.

# "grasp" or "push"
string primitive

# In the world frame (header.frame_id "world"); header.stamp is the stamp of the state it was ranked on, as the
# policy's own commands carry it. position: a grasp's centre at the top surface under it (the fingers close
# grasp_depth below it) or a push's start; orientation: the yaw about +z alone, the fingers' closing direction
# (grasp) or the direction of travel (push), wrapped to (-pi, pi].
geometry_msgs/PoseStamped pose

# Q(s, a): the expected reward of the action plus the discounted value of the state it leads to
float32 q_value

# The heightmap rotation the action was scored at: yaw = rotation * 2 pi / num_rotations
uint16 rotation
uint16 num_rotations

# The heightmap cell it acts on (row <-> world y, column <-> world x; row 0 at y_min, column 0 at x_min)
uint16 row
uint16 col

# true: an exploratory (epsilon-random) choice of a learning policy, not its greedy ranking
bool explored
