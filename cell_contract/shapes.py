"""Object shape names: what outcomes (`object_shape`, `target_shape`), scene markers and the
shape identifier call the objects. The sim makes them; the policy and the tools read them."""

# The `train` set (2-6 cm primitives that the 8 cm opening takes at almost any rotation): kept by
# name so that figures measured on it can be reproduced.
TRAINING_SHAPES = ("cube", "cuboid", "cylinder", "triangular_prism", "half_cylinder")
# The `blocks` set, toy blocks in the spirit of Zeng et al. 2018 sized against the 8 cm opening:
# most of them fit between the fingers across one side only.
BLOCK_SHAPES = ("cube", "bar", "flat_bar", "plate", "cylinder", "arch", "triangular_prism", "half_cylinder")
NOVEL_SHAPE = "novel"  # any held-out piece: a random_urdfs mesh, an L/T/U piece, a scene file's own mesh
# Identifier classes follow this order: new names go before NOVEL_SHAPE, never between old ones.
SHAPES = TRAINING_SHAPES + tuple(s for s in BLOCK_SHAPES if s not in TRAINING_SHAPES) + (NOVEL_SHAPE,)
# The object sets a scene draws from (grasp_sim_node `object_set`, the env's and the tools' --object-set;
# grasp_sim_node/objects.py has what each holds).
OBJECT_SETS = ("blocks", "irregular", "blocks_irregular", "train", "novel", "mixed")
# Each named shape's own colour (RGBA), the same in every set. With `random_colours` off, colour gives the
# shape away: the colour-only policy (scripted_policy_node, mode colour) grasps by it.
SHAPE_COLOURS = {
    "cube": (0.85, 0.15, 0.15, 1.0),
    "cuboid": (0.15, 0.55, 0.90, 1.0),
    "cylinder": (0.20, 0.75, 0.25, 1.0),
    "triangular_prism": (0.95, 0.75, 0.10, 1.0),
    "half_cylinder": (0.65, 0.30, 0.85, 1.0),
    "bar": (0.95, 0.50, 0.10, 1.0),
    "flat_bar": (0.10, 0.75, 0.75, 1.0),
    "plate": (0.95, 0.50, 0.70, 1.0),
    "arch": (0.55, 0.35, 0.15, 1.0),
}
