"""The grasping cell: a tabletop, a Panda arm, a cluttered scene, two primitives, a camera.

Pure PyBullet (DIRECT), no ROS: the node, the Gymnasium env and the tests drive it alike.
Seeded: one seed and one sequence of commands give one sequence of scenes and outcomes.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, field, replace

import numpy as np
import pybullet as p
import pybullet_data

from cell_contract.outcome import Outcome

from .arm import PandaArm, hand_orientation
from .backdrop import TABLE_URDF, StaticBackdrop, invisible_urdf
from .camera import RGBDCamera
from .cell_config import CellConfig
from .objects import DROP_SPREAD_OF_FAMILY, FAMILY_OF_SET, NOVEL_SHAPE, TARGET_SHAPES_OF_SET, ObjectFactory, SceneObject
from .rest import RestWatch, allow_sleep, at_rest, put_to_sleep
from .scene_file import SceneEntry, parse_scene_file

TIME_STEP = 1.0 / 240.0
# Below this finger opening (m) the gripper counts as fully closed: whatever touches both fingers
# then is pinched at an edge, not held between the pads.
FULLY_CLOSED_OPENING = 0.004
SLEEP_CHECK_EVERY = 4  # physics steps between RestWatch checks (CellConfig.sleep_each_at_rest): one IK chunk


@dataclass
class StepCounter:
    steps: int = 0
    listeners: list = field(default_factory=list)  # called as fn(sim_time) every `every` steps
    every: int = 24


class GraspCell:
    def __init__(self, config: CellConfig = CellConfig()):
        self.config = config
        self.client = -1
        self.world_builds = 0
        self.backdrop = StaticBackdrop() if config.static_backdrop else None
        self._mesh_scaling: dict = {}
        self._scene_entries = self._read_scene_file(config)
        self._build_world()
        self.rng = np.random.default_rng(config.seed)
        self.clock = StepCounter()
        self.rest_watch = RestWatch()
        self.objects: list[SceneObject] = []
        self.grasp_attempts = 0
        self.scene_count = 0
        self.scene_objects = 0  # objects the current scene started with, after settling
        self._consecutive_failures = 0  # grasps (max_failures)
        self._failed_actions = 0  # grasps and pushes (max_failed_actions)
        self._scene_actions = 0
        self._next_object_id = 0
        self.target_shape = config.target_shape  # the target in force ('' = untargeted)
        self.reset_scene()

    def _build_world(self) -> None:
        """A fresh PyBullet client with the table, the arm and the camera (no objects)."""
        self._disconnect()
        self.client = p.connect(p.DIRECT)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        p.setTimeStep(TIME_STEP, physicsClientId=self.client)
        p.setPhysicsEngineParameter(numSolverIterations=self.config.solver_iterations, physicsClientId=self.client)
        visual = self.backdrop is None  # with a backdrop, table and arm are drawn only in its own client
        self.table = p.loadURDF(TABLE_URDF if visual else invisible_urdf(TABLE_URDF),
                                physicsClientId=self.client)  # table top at z = 0
        p.changeDynamics(self.table, -1, lateralFriction=0.8, physicsClientId=self.client)
        self.arm = PandaArm(self.client, visual=visual, ik_iterations=self.config.ik_iterations,
                            ik_stride=self.config.ik_stride, move_ik_iterations=self.config.move_ik_iterations)
        if self.backdrop is not None:
            self.backdrop.bind(self.client, self.table, self.arm.body)
        self.camera = RGBDCamera(self.client, self.config.camera, self.backdrop)
        self.factory = ObjectFactory(self.client, self._mesh_scaling)
        self.world_builds += 1

    # --- configuration -------------------------------------------------------------------
    def reconfigure(self, **changes) -> None:
        """Change config fields (validated; a scene file is read now, so a bad one changes nothing);
        scene-shaping ones apply at the next reset."""
        config = replace(self.config, **changes)
        if "scene_file" in changes:
            self._scene_entries = self._read_scene_file(config)
        self.config = config
        # the arm holds its IK settings (they reach a rebuilt world through _build_world)
        self.arm.ik_iterations, self.arm.ik_stride = config.ik_iterations, config.ik_stride
        self.arm.move_ik_iterations = config.move_ik_iterations
        if not self.config.target_shape or not self.config.retarget_each_scene:
            self.target_shape = self.config.target_shape  # a fixed target applies at once
        if "camera" in changes:
            self.camera = RGBDCamera(self.client, self.config.camera, self.backdrop)

    def _disconnect(self) -> None:
        if self.client >= 0 and p.isConnected(self.client):
            p.disconnect(self.client)

    def close(self) -> None:
        self._disconnect()
        if self.backdrop is not None:
            self.backdrop.close()

    # --- time ----------------------------------------------------------------------------
    @property
    def sim_time(self) -> float:
        return self.clock.steps * TIME_STEP

    @property
    def sim_time_ns(self) -> int:
        return self.clock.steps * 1_000_000_000 // 240

    def step(self, count: int) -> None:
        for _ in range(count):
            p.stepSimulation(physicsClientId=self.client)
            self.clock.steps += 1
            if self.config.sleep_each_at_rest and self.clock.steps % SLEEP_CHECK_EVERY == 0:
                self.rest_watch.check(self.client, [obj.body for obj in self.objects])
            if self.clock.listeners and self.clock.steps % self.clock.every == 0:
                for listener in self.clock.listeners:
                    listener(self.sim_time)

    def idle(self, seconds: float) -> None:
        """Let time pass with the scene at rest, without stepping physics: idle frames then
        never change what a seed and a command sequence produce, however the wall clock runs."""
        self.clock.steps += max(1, int(round(seconds * 240)))

    def settle(self) -> None:
        """Step until every object is at rest (or settle_steps pass); with `sleeping`, a scene at rest sleeps."""
        for _ in range(0, self.config.settle_steps, 12):
            self.step(12)
            if self.at_rest():
                if self.config.sleeping:
                    put_to_sleep(self.client, [obj.body for obj in self.objects])
                break

    def at_rest(self) -> bool:
        """Whether every object is at rest (grasp_sim_node.rest.at_rest)."""
        return at_rest(self.client, [obj.body for obj in self.objects])

    def _add_object(self, obj: SceneObject) -> None:
        self._next_object_id += 1
        if self.config.sleeping:
            allow_sleep(self.client, obj.body)
        self.objects.append(obj)

    # --- scene ---------------------------------------------------------------------------
    def _read_scene_file(self, config: CellConfig) -> list[SceneEntry]:
        return parse_scene_file(config.scene_file, config.workspace) if config.scene_file else []

    def reload_scene_file(self) -> None:
        """Read the scene file again (it may have been edited); a bad one raises and changes nothing."""
        self._scene_entries = self._read_scene_file(self.config)

    def reset_scene(self) -> None:
        """Remove every object and drop `num_objects` new ones into a cluster (or place the scene
        file's objects)."""
        every = self.config.rebuild_world_every
        if every and self.scene_count and self.scene_count % every == 0:
            self._build_world()  # drops every object with the old client
        else:
            for obj in self.objects:
                p.removeBody(obj.body, physicsClientId=self.client)
        self.objects = []
        self.rest_watch.forget()
        self.arm.go_home()
        if self._scene_entries:
            self._place_scene_file()
        else:
            self._drop_scene()
        self.scene_count += 1
        self.scene_objects = len(self.objects)
        self._consecutive_failures = 0
        self._failed_actions = 0
        self._scene_actions = 0

    def _place_scene_file(self) -> None:
        """The scene file's objects at their poses, then the world settles."""
        for entry in self._scene_entries:
            orientation = p.getQuaternionFromEuler(entry.rpy)
            if entry.mesh_path is None:
                obj = self.factory.create_shape(entry.mesh, self._next_object_id, entry.position, orientation,
                                                scale=entry.scale)
                p.changeVisualShape(obj.body, -1, rgbaColor=entry.colour, physicsClientId=self.client)
                obj = replace(obj, colour=entry.colour)
            else:
                obj = self.factory.create_from_file(entry.mesh_path, self._next_object_id, entry.position,
                                                    orientation, entry.scale, entry.colour)
            self._add_object(obj)
        self.settle()
        self._remove_lost_objects()

    def _drop_scene(self) -> None:
        ws, cfg = self.config.workspace, self.config
        if cfg.target_shape and cfg.retarget_each_scene:
            shapes = TARGET_SHAPES_OF_SET[cfg.object_set]
            self.target_shape = shapes[int(self.rng.integers(len(shapes)))]
        centre = (
            self.rng.uniform(ws.x_min + cfg.drop_margin, ws.x_max - cfg.drop_margin),
            self.rng.uniform(ws.y_min + cfg.drop_margin, ws.y_max - cfg.drop_margin),
        )
        for _ in range(3):  # refill what bounced off the workspace while dropping
            for _ in range(cfg.num_objects - len(self.objects)):
                # targeted mode: every scene holds at least one object of the target shape
                self._drop_object(centre, self.target_shape if self._targets_left() == 0 else None)
            self.settle()
            self._remove_lost_objects()
            if len(self.objects) == cfg.num_objects:
                break

    def _targets_left(self) -> int | None:
        """Objects of the target shape in the scene (None when untargeted)."""
        target = self.target_shape
        return sum(o.shape == target for o in self.objects) if target else None

    def _drop_object(self, centre, shape: str | None = None) -> None:
        """Drop one object of the current set near `centre` (of `shape` when given)."""
        spread = self.config.drop_spread
        if spread is None:
            spread = DROP_SPREAD_OF_FAMILY[FAMILY_OF_SET[self.config.object_set]]
        radius = spread * math.sqrt(self.rng.random())
        angle = self.rng.uniform(0, 2 * math.pi)
        position = (centre[0] + radius * math.cos(angle), centre[1] + radius * math.sin(angle),
                    self.rng.uniform(0.06, 0.10))
        yaw = self.rng.uniform(0, 2 * math.pi)
        if shape is None:
            obj = self.factory.create(self.config.object_set, self._next_object_id, position, yaw, self.rng)
        elif shape == NOVEL_SHAPE:
            held_out = "novel" if FAMILY_OF_SET[self.config.object_set] == "train" else "irregular"
            obj = self.factory.create(held_out, self._next_object_id, position, yaw, self.rng)
        else:
            obj = self.factory.create_shape(shape, self._next_object_id, position,
                                            p.getQuaternionFromEuler((0.0, 0.0, yaw)), self.rng,
                                            FAMILY_OF_SET[self.config.object_set])
        if self.config.random_colours:
            hue, saturation, value = self.rng.uniform(0, 1), self.rng.uniform(0.4, 0.9), self.rng.uniform(0.45, 0.95)
            colour = (*colorsys.hsv_to_rgb(hue, saturation, value), 1.0)
            p.changeVisualShape(obj.body, -1, rgbaColor=colour, physicsClientId=self.client)
            obj = replace(obj, colour=colour)
        self._add_object(obj)
        self.step(30)  # let each fall before the next, so none spawns inside another

    def object_pose(self, obj: SceneObject):
        position, orientation = p.getBasePositionAndOrientation(obj.body, physicsClientId=self.client)
        return np.array(position), np.array(orientation)

    def object_box(self, obj: SceneObject) -> tuple[np.ndarray, np.ndarray, tuple[float, float, float]]:
        """(centre, quaternion xyzw, size) of the object's bounding box in `world`: what its scene
        marker shows."""
        position, orientation = self.object_pose(obj)
        rotation = np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
        return position + rotation @ np.asarray(obj.box_offset), orientation, obj.scale

    def _remove_lost_objects(self) -> list[SceneObject]:
        """Objects pushed off the workspace or fallen through are taken out of the scene."""
        ws, kept, lost = self.config.workspace, [], []
        for obj in self.objects:
            (x, y, z), _ = self.object_pose(obj)
            if ws.contains(x, y) and z > -0.05:
                kept.append(obj)
            else:
                p.removeBody(obj.body, physicsClientId=self.client)
                lost.append(obj)
        self.objects = kept
        return lost

    # --- commands ------------------------------------------------------------------------
    def check_command(self, x: float, y: float, z: float, yaw: float) -> str | None:
        """Reason the command cannot be executed, or None when it can."""
        values = {"x": x, "y": y, "z": z, "yaw": yaw}
        bad = [k for k, v in values.items() if not math.isfinite(v)]
        if bad:
            return f"non-finite {', '.join(bad)}"
        ws = self.config.workspace
        if not ws.contains(x, y, z):
            return (f"({x:.3f}, {y:.3f}, {z:.3f}) outside workspace x[{ws.x_min}, {ws.x_max}) "
                    f"y[{ws.y_min}, {ws.y_max}) z[{ws.z_min}, {ws.z_max})")
        return None

    def rejected(self, primitive: str, reason: str, x=math.nan, y=math.nan, z=math.nan, yaw=math.nan) -> Outcome:
        return self._outcome(primitive, executed=False, message=reason, x=x, y=y, z=z, yaw=yaw)

    def grasp(self, x: float, y: float, z: float, yaw: float) -> Outcome:
        """Approach from above, descend, close, lift; every lifted object leaves the scene.

        `z` is the top surface at the grasp point (as a heightmap gives it); the grasp point goes
        `grasp_depth` below it, never lower than `min_grasp_height` above the table. Success: at the
        top of the lift an object is held between the finger pads (it touches both fingers, which
        are not fully closed) and its lowest point is above `lift_height`.
        """
        reason = self.check_command(x, y, z, yaw)
        if reason:
            return self.rejected("grasp", reason, x, y, z, yaw)
        grasp_z = max(z - self.config.grasp_depth, self.config.min_grasp_height)
        arm = self.arm
        orientation = hand_orientation(arm.reachable_closing_yaw((x, y, grasp_z), yaw))
        arm.set_fingers(0.04, 0, self.step)
        arm.teleport_to((x, y, grasp_z + 0.12), orientation)
        arm.move_to((x, y, grasp_z + 0.12), orientation, 12, self.step)
        # Guarded: a finger that lands on top of an object stops the descent there, as a force
        # limit would, rather than pressing into it (position control at full force sank the
        # fingers 1 cm into a 10 cm bar's ends and then carried it off between them).
        arm.move_to((x, y, grasp_z), orientation, 96, self.step, stop_when=arm.resting_on_something)
        arm.set_fingers(0.0, 72, self.step, until_still=self.config.close_until_still)
        shut_on_nothing = self.config.empty_close_skips_lift and (
            arm.finger_opening() <= FULLY_CLOSED_OPENING and not arm.touches_any(o.body for o in self.objects))
        if not shut_on_nothing:
            arm.move_to((x, y, grasp_z + 0.20), orientation, 96, self.step, ik_stride=self.config.lift_ik_stride)
        lifted = [o for o in self.objects if self._lowest_point(o) > self.config.lift_height]
        lifted.sort(key=lambda o: -self.object_pose(o)[0][2])
        open_enough = arm.finger_opening() > FULLY_CLOSED_OPENING
        held = [o for o in lifted if open_enough and all(arm.pinching(o.body))]
        for obj in lifted:
            p.removeBody(obj.body, physicsClientId=self.client)
        self.objects = [o for o in self.objects if o not in lifted]
        self.grasp_attempts += 1
        success = bool(held)
        self._consecutive_failures = 0 if success else self._consecutive_failures + 1
        picked = held[0] if held else (lifted[0] if lifted else None)
        # the picked object first, then the others highest first
        shapes = [picked.shape] + [o.shape for o in lifted if o is not picked] if picked else []
        return self._finish("grasp", success, picked, x, y, z, yaw, lifted_shapes=",".join(shapes),
                            double_lift=len(lifted) > 1, lifted=len(lifted))

    def _lowest_point(self, obj: SceneObject) -> float:
        return float(p.getAABB(obj.body, physicsClientId=self.client)[0][2])

    def push(self, x: float, y: float, z: float, yaw: float) -> Outcome:
        """Closed fingers at height `z` (at least 1.5 cm), moved `push_length` along `yaw`."""
        reason = self.check_command(x, y, z, yaw)
        if reason:
            return self.rejected("push", reason, x, y, z, yaw)
        before = {o.object_id: self.object_pose(o)[0] for o in self.objects}
        push_z = min(max(z, 0.015), self.config.workspace.z_max)
        direction = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        start = np.array([x, y, push_z])
        # the closed fingers face across the push; either half turn of the hand pushes the same
        orientation = hand_orientation(self.arm.reachable_closing_yaw(start, yaw + math.pi / 2))
        end = start + self.config.push_length * direction
        arm = self.arm
        arm.set_fingers(0.0, 0, self.step)
        arm.teleport_to(start + (0, 0, 0.12), orientation)
        arm.move_to(start, orientation, 72, self.step)
        arm.move_to(end, orientation, 120, self.step)
        if self.config.push_retreat:
            arm.move_to(end + (0, 0, 0.12), orientation, 48, self.step)
        moved, moved_by = None, 0.0
        for obj in self.objects:
            shift = float(np.linalg.norm((self.object_pose(obj)[0] - before[obj.object_id])[:2]))
            if shift > max(moved_by, 0.01):
                moved, moved_by = obj, shift
        return self._finish("push", moved is not None, moved, x, y, z, yaw)

    def _finish(self, primitive: str, success: bool, obj: SceneObject | None, x, y, z, yaw,
                lifted_shapes: str = "", double_lift: bool = False, lifted: int = 0) -> Outcome:
        """Home the arm, settle, tidy the scene, reset when empty or stuck; build the outcome."""
        self.arm.go_home()
        self.settle()
        removed = lifted + len(self._remove_lost_objects())
        self._scene_actions += 1
        failed = not success and removed == 0  # made no progress at all
        self._failed_actions = self._failed_actions + 1 if failed else 0
        target = self.target_shape  # the attempt's target, before a reset may draw the next
        scene_objects = self.scene_objects  # the scene this action acted on, before a reset
        cfg = self.config
        reason = ""
        if not self.objects:
            reason = "cleared"
        elif self._targets_left() == 0:  # targeted: nothing left to find
            reason = "targets_gone"
        elif (self._consecutive_failures >= cfg.max_failures
              or (cfg.max_failed_actions and self._failed_actions >= cfg.max_failed_actions)):
            reason = "failures"
        elif cfg.max_scene_actions and self._scene_actions >= cfg.max_scene_actions:
            reason = "action_cap"
        if cfg.novelty_after and self.grasp_attempts == cfg.novelty_after and primitive == "grasp":
            # The novelty switch is sharp: a fresh scene of the new set right after attempt N.
            self.config = replace(cfg, object_set=cfg.novelty_set)
            reason = reason or "novelty"
        if reason:
            self.reset_scene()
        return self._outcome(
            primitive, executed=True, target_shape=target, success=success,
            object_id=obj.object_id if obj else -1, object_shape=obj.shape if obj else "",
            target_hit=bool(primitive == "grasp" and success and target and obj.shape == target),
            scene_reset=bool(reason), x=x, y=y, z=z, yaw=yaw, lifted_shapes=lifted_shapes,
            double_lift=double_lift, objects_removed=removed, scene_objects=scene_objects, reset_reason=reason,
        )

    def _outcome(self, primitive: str, executed: bool, target_shape: str | None = None, **values) -> Outcome:
        values.setdefault("scene_objects", self.scene_objects)
        return Outcome(
            primitive=primitive, executed=executed, attempt=self.grasp_attempts,
            target_shape=self.target_shape if target_shape is None else target_shape,
            objects_remaining=len(self.objects),
            stamp_ns=self.sim_time_ns, **values,
        )

    # --- sensing -------------------------------------------------------------------------
    def render(self) -> tuple[np.ndarray, np.ndarray]:
        return self.camera.render()

    def render_labelled(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """RGB, depth and (H, W) int32 object ids (-1: table, arm or nothing), the sim's ground
        truth for training and scoring a shape identifier."""
        rgb, depth, bodies = self.camera.render(segmentation=True)
        object_ids = np.full(bodies.shape, -1, dtype=np.int32)
        for obj in self.objects:
            object_ids[bodies == obj.body] = obj.object_id
        return rgb, depth, object_ids

    def shape_of(self) -> dict[int, str]:
        """object id -> shape name of the objects in the scene."""
        return {o.object_id: o.shape for o in self.objects}
