"""The grasping cell's configuration: the scene, the primitives' parameters and the physics settings."""

from __future__ import annotations

from dataclasses import dataclass

from cell_contract.grid import Workspace

from .camera import CameraConfig
from .objects import OBJECT_SETS, SHAPES


@dataclass(frozen=True)
class CellConfig:
    num_objects: int = 8
    object_set: str = "blocks"  # one of OBJECT_SETS
    # a scene file (grasp_sim_node/scene_file.py): every reset places its objects instead of
    # dropping `num_objects` of `object_set`; "" = random drops
    scene_file: str = ""
    target_shape: str = ""  # "" = untargeted
    # targeted: every new scene draws its own target among the object set's shapes, so one
    # network learns to follow the target (mask) rather than one shape's look
    retarget_each_scene: bool = False
    # every object gets a random colour instead of its shape's own: shape must then be seen, not
    # read off the colour (each training shape otherwise has one fixed colour)
    random_colours: bool = False
    seed: int = 0
    workspace: Workspace = Workspace()
    camera: CameraConfig = CameraConfig()
    # objects fall within this radius of a random cluster centre; None = the object set's own
    # (DROP_SPREAD_OF_FAMILY: 8 cm for the small earlier shapes, 15 cm for blocks, which piled up
    # three deep within 8 cm)
    drop_spread: float | None = None
    drop_margin: float = 0.10  # keep the cluster centre this far inside the workspace
    max_failures: int = 10  # consecutive failed grasps before the scene counts as stuck
    # consecutive failed actions (a grasp that removed nothing, a push that moved nothing) before
    # the scene is reset, as in the test protocol of Zeng et al. 2018 (0 = off)
    max_failed_actions: int = 0
    max_scene_actions: int = 0  # executed actions after which the scene is reset (0 = off)
    lift_height: float = 0.10  # an object whose base rises above this (m) is lifted
    grasp_depth: float = 0.02  # the grasp point goes this far below the commanded top surface
    min_grasp_height: float = 0.005  # ... but never lower than this above the table (m): flat objects need it
    push_length: float = 0.10
    settle_steps: int = 240  # upper bound; settling stops early once the scene is at rest
    novelty_after: int = 0  # after this many grasp attempts switch to `novelty_set` (0 = never)
    novelty_set: str = "blocks_irregular"
    # PyBullet never frees the shapes of removed bodies (about 80 kB per mesh object), so
    # the world is rebuilt in a fresh client every this many scenes to bound memory.
    rebuild_world_every: int = 100
    # Render the table and the parked arm once (grasp_sim_node.backdrop) and each frame only the objects:
    # the same images at a fraction of the cost. False draws the whole scene every frame.
    static_backdrop: bool = True
    # Bullet's constraint solver iterations per step (PyBullet's default). 20 saves 30-35 % of the CPU per action
    # and keeps the outcomes of the old training shapes, but not of the blocks set: grasp success 62 -> 54 %,
    # pushes that move an object 93 -> 77 % (results/physics-solver/, grasp_sim_node.outcome_study).
    solver_iterations: int = 50
    # A scene that settling finds at rest sleeps until something touches it (grasp_sim_node.rest): a sleeping
    # object costs no collision test or solver work. With close_until_still: grasp success and pushes that move
    # an object within the intervals of the physics before them, over 24 seeds (results/physics-steps/).
    sleeping: bool = True
    # The grasp's close ends once both fingers have stopped (arm.FINGER_STILL_SPEED), within 16-72 steps,
    # instead of always taking 72.
    close_until_still: bool = True
    # Between settles, every object at rest at two checks in a row (every 4 steps) that touches something is put to
    # sleep (grasp_sim_node.rest.RestWatch): what the hand lifted an object away from, or a pile a rolling cylinder
    # left, stops costing solver work before the next settle. Grasp success and pushes that move an object within
    # the intervals of the physics before, over 24 seeds (results/physics-ik/).
    sleep_each_at_rest: bool = True
    # per inverse-kinematics solution (PyBullet's maxNumIterations; the null-space task holds it about 2 mm off the
    # target, so it never reaches its residual and runs them all: results/physics-ik/). 20 lowered
    # grasp success from 58.2 to 47.3 % on seeds 100-107 (results/physics-steps/), so it stays at 50.
    ik_iterations: int = 50
    # the same for each solution along a Cartesian move (PandaArm.move_to), which starts from the arm's state a few
    # millimetres from its answer; ik_iterations is then for the poses reached from afar (the approach's teleport,
    # the reach checks), where fewer iterations end centimetres off. 30, 20 and 10 would save 8-15 % of a learning
    # cell's sim CPU, but executed from the same world states they moved an object in 2.1-17.6 points fewer pushes
    # (results/physics-ik-moves/), so it stays 50.
    move_ik_iterations: int = 50
    # A Cartesian move solves the IK every this many 4-step chunks (1: every chunk), the joint targets stepped along
    # the joint-space line between two solutions in between (PandaArm.move_to). Each solution starts from the arm's
    # lagging state, so fewer of them bring the arm less near a pose it reaches badly: 2 and 3 passed the outcome
    # rule but, with the rest watch, missed the isolated cube of scenes/adversarial/05_cubes_2x2 (the descent
    # ended 4.2 and 5.4 cm above its target, not 2.5), so it stays at 1 (results/physics-ik/).
    ik_stride: int = 1
    # the grasp's lift alone solves the IK every this many chunks (the descent, where the stride lost reach, keeps
    # ik_stride): 3 takes a grasp from 58 IK solutions to 42. With sleep_each_at_rest: grasp success and pushes that
    # move an object within the intervals of the physics before, over 24 seeds (results/physics-ik/).
    lift_ik_stride: int = 3
    # A grasp whose close ended with the fingers shut and no object touching the arm has its outcome decided: nothing
    # is held and the lift can raise nothing, so its lift (96 steps) is skipped and the outcome computed as after one.
    # Executed from the same world states, with and without the skip, 600 grasps of three learning runs had the same
    # outcome every one (results/physics-primitives/paired/); the scripted study kept its intervals over 48 seeds.
    empty_close_skips_lift: bool = True
    # After a push the hand rises 12 cm (48 steps) before it goes home; False sends it home from the push's end
    # (teleported, as after every primitive) and reads the push's result there. Left on: from the same world states,
    # 1034 pushes moved an object 1.3 points more often without the rise (95 % interval 0.4-2.1), beyond the
    # measurement's 2-point margin (results/physics-primitives/paired/).
    push_retreat: bool = True

    def __post_init__(self) -> None:
        if self.object_set not in OBJECT_SETS:
            raise ValueError(f"object_set must be one of {OBJECT_SETS}, got {self.object_set!r}")
        if self.target_shape and self.target_shape not in SHAPES:
            raise ValueError(f"target_shape must be '' or one of {SHAPES}, got {self.target_shape!r}")
        if self.novelty_set not in OBJECT_SETS:
            raise ValueError(f"novelty_set must be one of {OBJECT_SETS}, got {self.novelty_set!r}")
        if not 1 <= self.solver_iterations <= 1000:
            raise ValueError(f"solver_iterations must be in 1..1000, got {self.solver_iterations}")
        for name in ("ik_iterations", "move_ik_iterations"):
            if not 1 <= getattr(self, name) <= 1000:
                raise ValueError(f"{name} must be in 1..1000, got {getattr(self, name)}")
        for name in ("ik_stride", "lift_ik_stride"):
            if not 1 <= getattr(self, name) <= 8:
                raise ValueError(f"{name} must be in 1..8, got {getattr(self, name)}")
        if not 1 <= self.num_objects <= 30:
            raise ValueError(f"num_objects must be in 1..30, got {self.num_objects}")
        for name in ("max_failed_actions", "max_scene_actions"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0 (0 = off), got {getattr(self, name)}")
