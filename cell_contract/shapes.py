"""Object shape names: what outcomes (`object_shape`, `target_shape`), scene markers and the
shape identifier call the objects. The sim makes them; the policy and the tools read them."""

TRAINING_SHAPES = ("cube", "cuboid", "cylinder", "triangular_prism", "half_cylinder")
NOVEL_SHAPE = "novel"  # any held-out random_urdfs mesh
SHAPES = TRAINING_SHAPES + (NOVEL_SHAPE,)

# The object sets a scene draws from (grasp_sim_node `object_set`, the env's and the tools' --object-set):
# the training shapes, the held-out novel meshes, or both.
OBJECT_SETS = ("train", "novel", "mixed")
