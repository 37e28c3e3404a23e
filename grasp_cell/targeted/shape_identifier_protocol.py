"""The shape identifier's protocol (`grasp_cell identify`): every knob of its data, training and scoring, named,
and stored with the weights and in metrics.json."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from policy_node.shape_identifier import IdentifierConfig


@dataclass
class IdentifierProtocol:
    """Every knob of data, training and scoring, named (stored in the weights file and metrics.json)."""

    # data
    object_set: str = "mixed"
    num_objects: int = 8
    train_scenes: int = 240
    heldout_scenes: int = 60
    snapshots_per_scene: int = 3  # the scene as dropped + after (snapshots - 1) random primitives
    train_seed: int = 1001  # sim seed of the training scenes
    heldout_seed: int = 2002  # sim seed of the held-out scenes (never seen in training)
    random_colours: bool = False  # the sim gives every object a random colour (grasp_sim_node random_colours)
    # training
    steps: int = 2000
    batch_size: int = 8
    crop_cells: int = 128  # square training crops (the net is fully convolutional; 224 at test time)
    lr: float = 3e-3
    lr_final_fraction: float = 0.05  # cosine decay to lr * this
    weight_decay: float = 1e-4
    background_weight: float = 0.2  # object cells are ~6 % of a heightmap
    # per-cell loss weight of each object class: "none" (1), or "balanced" (inverse to its share of the training
    # object cells, mean 1), so small shapes (cubes, cylinders) weigh as much as large ones (bars, arches)
    class_weighting: str = "none"
    validation_scenes: int = 0  # the first scenes of the training seed, kept out of training, scored to choose settings
    continued_from: str = ""  # the identifier file whose weights training started from ("" = from scratch)
    recolour_probability: float = 0.5  # per object and sample: hue replaced, so geometry must carry the label
    # torch threads (0 = torch's default). One: on this 2-core machine, shared with other runs, a training step
    # took 94 ms on 1 thread and 1056 ms on 2 (OpenMP barriers stall when a core is busy elsewhere)
    torch_threads: int = 1
    seed: int = 0  # network init, crops and augmentation
    # scoring
    min_blob_cells: int = 20  # scoring only: objects with fewer visible cells are not scored per blob (nor shapes for IoU)
    colour_baseline_tolerance: float = 0.06  # chromaticity distance to a training shape's colour
    architecture: IdentifierConfig = field(default_factory=IdentifierConfig)

    def to_dict(self) -> dict:
        data = asdict(self)
        data["architecture"] = self.architecture.to_dict()
        return data

    @classmethod
    def from_dict(cls, data: dict) -> IdentifierProtocol:
        values = dict(data)
        values["architecture"] = IdentifierConfig.from_dict(values.get("architecture", {}))
        return cls(**values)
