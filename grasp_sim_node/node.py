"""grasp_sim_node: the PyBullet cell over ROS 2 topics (see msgs_doc/grasp_sim_node.md).

Commands run on a worker thread so the executor keeps answering: a command that arrives
while a primitive runs is answered with a WARN "busy" outcome, never queued silently.
"""

from __future__ import annotations

import math
import queue
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TransformStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

try:
    from tf2_msgs.msg import TFMessage
except ImportError:  # a pip install builds tf2_msgs at `make` (interfaces/build_interfaces.py)
    TFMessage = None
try:
    from grasp_cell_interfaces.msg import ActionOutcome
except ImportError:  # built at `make` too: without it only the DiagnosticArray outcome is published
    ActionOutcome = None

from cell_contract import names
from cell_contract.compressed import compressed_color, compressed_depth
from cell_contract.geometry import quaternion_problem, quaternion_to_yaw
from cell_contract.images import camera_info_from_intrinsics, depth_to_millimetres, numpy_to_image
from cell_contract.liveliness import LivelinessWatch, offer_liveliness
from cell_contract.node_main import run_node
from cell_contract.outcome import BUSY_MESSAGE, to_action_outcome, to_status
from cell_contract.messages import pose_stamped
from cell_contract.params import WORKSPACE_PARAMETERS, check_choice, declare, declare_workspace, workspace_from
from cell_contract.qos import EVENT_QUEUE_DEPTH, event_qos, latched_qos, stream_qos
from cell_contract.sim_time import to_nanoseconds, to_time_msg

from .camera import CameraConfig
from .cell import CellConfig, GraspCell
from .objects import OBJECT_SETS, SHAPES
from .transforms import (
    FrameTransform, camera_transforms, joint_transforms, relative, robot_description, root_link, urdf_joints,
)

TF_QUEUE_DEPTH = 100  # tf2_ros' broadcaster depth
# layout -> (colour encoding, depth encoding); the topics are names.CAMERA_LAYOUTS'
CAMERA_ENCODINGS = {"cell": ("rgb8", "32FC1"), "realsense": ("bgr8", "16UC1")}
MARKER_TYPES = {"cylinder": Marker.CYLINDER}  # every other object is shown as its bounding box


class GraspSimNode(Node):
    def __init__(self):
        super().__init__(names.SIM_NODE)
        self._declare_parameters()
        self._layout = self._param("camera_layout")
        if self._layout not in names.CAMERA_LAYOUTS:
            raise ValueError(check_choice("camera_layout", self._layout, tuple(names.CAMERA_LAYOUTS)))
        self.cell = GraspCell(self._cell_config())
        self._lock = threading.Lock()  # the PyBullet client is used by one thread at a time
        self._commands: queue.Queue = queue.Queue(maxsize=1)
        self._busy = threading.Event()
        self._stop = threading.Event()
        self._pace_origin = None  # (wall, sim) pair for real_time_factor pacing

        stream, latched = stream_qos(), latched_qos()
        self.clock_pub = self.create_publisher(Clock, names.CLOCK, stream)
        color_topic, depth_topic, color_info_topic, depth_info_topic = names.CAMERA_LAYOUTS[self._layout]
        self.color_pub = self.create_publisher(Image, color_topic, stream)
        self.depth_pub = self.create_publisher(Image, depth_topic, stream)
        # image_transport's names: the raw topic plus the transport's suffix
        self.color_compressed_pub = self.create_publisher(CompressedImage, color_topic + "/compressed", stream)
        self.depth_compressed_pub = self.create_publisher(CompressedImage, depth_topic + "/compressedDepth", stream)
        self.color_info_pub = self.create_publisher(CameraInfo, color_info_topic, stream)
        self.depth_info_pub = self.create_publisher(CameraInfo, depth_info_topic, stream)
        # A RealSense has no pose topic: its pose is the chain in /tf_static
        self.pose_pub = self.create_publisher(PoseStamped, names.CAMERA_POSE, latched) if self._layout == "cell" else None
        self.joint_pub = self.create_publisher(JointState, names.JOINT_STATES, stream)
        self.scene_pub = self.create_publisher(MarkerArray, names.SCENE, latched)
        # with a liveliness lease: a policy tells this sim stopped or cut off from this sim slow by it
        self.outcome_pub = self.create_publisher(DiagnosticArray, names.OUTCOME, offer_liveliness(event_qos()))
        # and the other way round: the cell notices when the policy that commands it stops answering
        self.policy_watch = LivelinessWatch(self, DiagnosticArray, names.POLICY_METRICS, "policy_node")
        self.action_outcome_pub = (None if ActionOutcome is None else
                                   self.create_publisher(ActionOutcome, names.ACTION_OUTCOME, event_qos()))
        self.target_pub = self.create_publisher(String, names.TARGET_SHAPE, latched)
        self._published_target = None
        self.description_pub = self.create_publisher(String, names.ROBOT_DESCRIPTION, latched)
        self.tf_pub = self.tf_static_pub = None
        if TFMessage is None:
            self.get_logger().warn("tf2_msgs is not importable: /tf and /tf_static are not published "
                                   "(pip installs: run `.venv/bin/python interfaces/build_interfaces.py`)")
        else:
            self.tf_pub = self.create_publisher(TFMessage, names.TF, stream_qos(TF_QUEUE_DEPTH))
            self.tf_static_pub = self.create_publisher(TFMessage, names.TF_STATIC, latched)
        self._arm_joints = urdf_joints(self.cell.arm.urdf_path.read_text())
        command_qos = stream_qos(EVENT_QUEUE_DEPTH)
        self.create_subscription(PoseStamped, names.GRASP_COMMAND, lambda m: self._on_command("grasp", m), command_qos)
        self.create_subscription(PoseStamped, names.PUSH_COMMAND, lambda m: self._on_command("push", m), command_qos)
        self.create_service(Trigger, names.RESET_SCENE_SERVICE, self._on_reset)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.cell.clock.listeners.append(self._on_sim_tick)
        self._idle_timer = None
        self._restart_idle_timer()
        self._worker = threading.Thread(target=self._work, name="primitives", daemon=True)
        self._worker.start()
        with self._lock:
            self._publish_frames_and_description()
            self._publish_state(camera_pose=True)
        self.get_logger().info(
            f"cell ready: {len(self.cell.objects)} objects ({self.cell.config.object_set}), seed {self.cell.config.seed}, "
            f"camera {self.cell.config.camera.width}x{self.cell.config.camera.height} on {self.color_pub.topic_name} "
            f"and {self.depth_pub.topic_name} ({', '.join(CAMERA_ENCODINGS[self._layout])})")

    # --- parameters ----------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        cam = CameraConfig()
        declare(self, "num_objects", 8, "objects dropped into each new scene", 1, 30)
        declare(self, "object_set", "blocks", "which objects new scenes use", choices=OBJECT_SETS)
        declare(self, "scene_file", "", "scene file whose objects every new scene places ('' = drop num_objects of "
                "object_set)")
        declare(self, "target_shape", "", "shape that counts as the target ('' = untargeted)", choices=("",) + SHAPES)
        declare(self, "retarget_each_scene", False, "targeted: each new scene draws its target among the object set's "
                "shapes (published on /grasp_cell/target_shape); trains one network for any target")
        declare(self, "random_colours", False, "every new object gets a random colour instead of its shape's own")
        declare(self, "seed", 0, "seed of scenes and drops (same seed + same commands = same outcomes)", 0, 2**31 - 1, read_only=True)
        declare(self, "novelty_after", 0, "grasp attempts after which scenes switch to novelty_set (0 = never)", 0, 10**9)
        declare(self, "novelty_set", "blocks_irregular", "object set used after novelty_after attempts",
                choices=OBJECT_SETS)
        declare(self, "max_failures", 10, "consecutive failed grasps after which the scene is reset", 1, 1000)
        declare(self, "max_failed_actions", 0, "consecutive failed actions (a grasp that removed nothing, a push that "
                "moved nothing) after which the scene is reset (0 = off)", 0, 10**6)
        declare(self, "max_scene_actions", 0, "executed actions after which the scene is reset (0 = off)", 0, 10**6)
        declare(self, "real_time_factor", 0.0, "0 = as fast as the CPU allows; 1 = paced to wall time", 0.0, 100.0)
        declare(self, "camera_rate", 1.0, "idle frames per wall second (0 = frames only after primitives)", 0.0, 30.0)
        declare(self, "jpeg_quality", 95, "JPEG quality of camera/color/image_raw/compressed", 1, 100)
        declare(self, "png_level", 3, "zlib level of camera/depth/image_raw/compressedDepth's PNG", 0, 9)
        declare(self, "camera_width", cam.width, "image width in pixels", 16, 1920, read_only=True)
        declare(self, "camera_height", cam.height, "image height in pixels", 16, 1080, read_only=True)
        declare(self, "camera_fov_deg", cam.vertical_fov_deg, "vertical field of view", 10.0, 120.0, read_only=True)
        declare(self, "camera_eye", list(cam.eye), "camera position in world (m)", read_only=True)
        declare(self, "camera_target", list(cam.target), "point the camera looks at in world (m)", read_only=True)
        declare(self, "camera_layout", "cell", "camera topics and encodings: cell (/camera/{color,depth}/image_raw, "
                "rgb8 + 32FC1 metres, /camera/pose) or realsense (realsense-ros' /camera/camera/color/image_raw and "
                "aligned_depth_to_color/image_raw, bgr8 + 16UC1 millimetres, the pose only in /tf_static)",
                choices=tuple(names.CAMERA_LAYOUTS), read_only=True)
        declare(self, "static_backdrop", True, "render the table and the parked arm once and each frame only the "
                "objects (the same images, about ten times faster); false draws the whole scene every frame",
                read_only=True)
        declare_workspace(self, "commands outside are rejected; objects leaving x/y are removed")

    def _param(self, name):
        return self.get_parameter(name).value

    def _cell_config(self) -> CellConfig:
        workspace = workspace_from({name: self._param(name) for name in WORKSPACE_PARAMETERS})
        camera = CameraConfig(
            width=self._param("camera_width"), height=self._param("camera_height"),
            vertical_fov_deg=self._param("camera_fov_deg"),
            eye=tuple(self._param("camera_eye")), target=tuple(self._param("camera_target")),
        )
        return CellConfig(
            num_objects=self._param("num_objects"), object_set=self._param("object_set"),
            scene_file=self._param("scene_file"),
            max_failed_actions=self._param("max_failed_actions"), max_scene_actions=self._param("max_scene_actions"),
            target_shape=self._param("target_shape"), retarget_each_scene=self._param("retarget_each_scene"),
            random_colours=self._param("random_colours"),
            seed=self._param("seed"),
            max_failures=self._param("max_failures"), workspace=workspace, camera=camera,
            static_backdrop=self._param("static_backdrop"),
            novelty_after=self._param("novelty_after"), novelty_set=self._param("novelty_set"),
        )

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        changes = {}
        for param in parameters:
            if param.name in ("object_set", "novelty_set"):
                reason = check_choice(param.name, param.value, OBJECT_SETS)
            elif param.name == "target_shape":
                reason = check_choice("target_shape", param.value, ("",) + SHAPES)
            else:
                reason = None
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            if param.name in ("object_set", "num_objects", "target_shape", "retarget_each_scene", "random_colours",
                              "max_failures", "novelty_after", "novelty_set", "scene_file", "max_failed_actions",
                              "max_scene_actions"):
                changes[param.name] = param.value
        if changes:
            with self._lock:
                try:
                    self.cell.reconfigure(**changes)
                except ValueError as error:  # a scene file that does not parse: refused, nothing changes
                    self.get_logger().error(f"refused {changes}: {error}")
                    return SetParametersResult(successful=False, reason=str(error))
            self.get_logger().info(f"reconfigured {changes} (scene contents change at the next reset)")
        if any(p.name == "camera_rate" for p in parameters):
            self._restart_idle_timer(next(p.value for p in parameters if p.name == "camera_rate"))
        return SetParametersResult(successful=True)

    # --- commands ------------------------------------------------------------------------
    def _on_command(self, primitive: str, msg: PoseStamped) -> None:
        position, orientation = msg.pose.position, msg.pose.orientation
        q = (orientation.x, orientation.y, orientation.z, orientation.w)
        xyz = (position.x, position.y, position.z)
        reason = quaternion_problem(*q)
        if msg.header.frame_id not in ("", names.WORLD_FRAME):
            reason = f"frame_id {msg.header.frame_id!r} is not {names.WORLD_FRAME!r}"
        yaw = quaternion_to_yaw(*q) if reason is None else math.nan
        if reason is None:
            reason = self.cell.check_command(*xyz, yaw)
        if reason is None and self._busy.is_set():  # a bad command is told what is wrong with it, busy or not
            reason = BUSY_MESSAGE
        if reason is not None:
            self.get_logger().warn(f"rejected {primitive}: {reason}", throttle_duration_sec=1.0)
            with self._lock:
                outcome = self.cell.rejected(primitive, reason, *xyz, yaw)
            self._publish_outcome(outcome, to_nanoseconds(msg.header.stamp))
            return
        self._busy.set()
        self._commands.put((primitive, xyz, yaw, to_nanoseconds(msg.header.stamp)))

    def _work(self) -> None:
        while not self._stop.is_set():
            try:
                primitive, xyz, yaw, command_stamp_ns = self._commands.get(timeout=0.2)
            except queue.Empty:
                continue
            accepting = False
            try:
                with self._lock:
                    self._pace_origin = (time.monotonic(), self.cell.sim_time)
                    execute = self.cell.grasp if primitive == "grasp" else self.cell.push
                    outcome = execute(*xyz, yaw)
                    # A command sent on this outcome is the next one, not a collision: accept it from
                    # now on (it runs once this lock is released, after s' is out). Cleared only after
                    # publishing, a policy that answers the outcome at once was told "busy".
                    self._busy.clear()
                    accepting = True
                    self._publish_outcome(outcome, command_stamp_ns)
                    self._publish_state()  # s': the first frame at or after the outcome stamp
                self.get_logger().info(
                    f"{primitive} #{outcome.attempt} at ({xyz[0]:.3f}, {xyz[1]:.3f}) yaw {math.degrees(yaw):.0f}: "
                    f"{'success' if outcome.success else 'fail'} {outcome.object_shape} "
                    f"({outcome.objects_remaining} left{', scene reset' if outcome.scene_reset else ''})")
            except Exception as error:  # keep serving: a failed primitive must not kill the cell
                if self._stop.is_set() or not rclpy.ok():
                    return  # shutting down mid-primitive: nothing left to publish to
                self.get_logger().error(f"{primitive} failed: {error!r}")
            finally:
                if not accepting:  # else the flag may already be a newly accepted command's
                    self._busy.clear()

    def _on_reset(self, request, response):
        if self._busy.is_set():
            response.success, response.message = False, BUSY_MESSAGE
            return response
        with self._lock:
            try:
                self.cell.reload_scene_file()
            except ValueError as error:  # edited into something wrong: keep the last good one, say why
                self.get_logger().error(f"scene file not reloaded: {error}")
                response.success, response.message = False, f"scene file not reloaded: {error}"
                return response
            self.cell.reset_scene()
            self._publish_state()
        response.success, response.message = True, f"new scene with {len(self.cell.objects)} objects"
        return response

    # --- publishing ----------------------------------------------------------------------
    def _restart_idle_timer(self, rate: float | None = None) -> None:
        rate = self._param("camera_rate") if rate is None else rate
        if self._idle_timer is not None:
            self.destroy_timer(self._idle_timer)
            self._idle_timer = None
        if rate > 0:
            self._idle_timer = self.create_timer(1.0 / rate, lambda: self._on_idle(1.0 / rate))

    def _on_idle(self, period: float) -> None:
        """While no primitive runs, sim time goes on (the scene is at rest) and a frame is shown."""
        if self._busy.is_set() or not self._lock.acquire(blocking=False):
            return
        try:
            self._pace_origin = None
            self.cell.idle(period)
            self._publish_state()
        finally:
            self._lock.release()

    def _on_sim_tick(self, sim_time: float) -> None:
        """Called from inside physics stepping: /clock at 10 Hz sim, and real-time pacing."""
        self.clock_pub.publish(Clock(clock=to_time_msg(sim_time)))
        factor = self._param("real_time_factor")
        if factor > 0 and self._pace_origin is not None:
            wall0, sim0 = self._pace_origin
            delay = wall0 + (sim_time - sim0) / factor - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def _publish_outcome(self, outcome, command_stamp_ns: int) -> None:
        """Both forms: the DiagnosticArray for its readers, then the typed one with the command's stamp."""
        array = DiagnosticArray()
        array.header.stamp = to_time_msg(outcome.stamp_ns * 1e-9)
        array.header.frame_id = names.WORLD_FRAME
        array.status = [to_status(outcome)]
        self.outcome_pub.publish(array)
        if self.action_outcome_pub is not None:
            self.action_outcome_pub.publish(to_action_outcome(outcome, command_stamp_ns, names.WORLD_FRAME))

    def _publish_state(self, camera_pose: bool = False) -> None:
        """Clock, one RGB-D frame with camera infos, joint states and scene markers, one stamp."""
        cell = self.cell
        stamp = to_time_msg(cell.sim_time_ns * 1e-9)
        self.clock_pub.publish(Clock(clock=stamp))
        if cell.target_shape != self._published_target:  # before the frame: a policy masks it by this target
            self.target_pub.publish(String(data=cell.target_shape))
            self._published_target = cell.target_shape
        rgb, depth = cell.render()
        optical = names.CAMERA_OPTICAL_FRAME
        info = camera_info_from_intrinsics(cell.camera.intrinsics, stamp, optical)
        self.color_info_pub.publish(info)
        self.depth_info_pub.publish(info)
        color_encoding, depth_encoding = CAMERA_ENCODINGS[self._layout]
        color = rgb if color_encoding == "rgb8" else rgb[:, :, ::-1]
        depth = depth if depth_encoding == "32FC1" else depth_to_millimetres(depth)
        self.color_pub.publish(numpy_to_image(color, color_encoding, stamp, optical))
        self.depth_pub.publish(numpy_to_image(depth, depth_encoding, stamp, optical))
        # image_transport's way: encode only for someone listening
        if self.color_compressed_pub.get_subscription_count() > 0:
            self.color_compressed_pub.publish(compressed_color(rgb, stamp, optical, self._param("jpeg_quality")))
        if self.depth_compressed_pub.get_subscription_count() > 0:
            self.depth_compressed_pub.publish(compressed_depth(depth, stamp, optical, depth_encoding,
                                                               self._param("png_level")))
        if camera_pose and self.pose_pub is not None:
            self.pose_pub.publish(self._camera_pose(stamp))
        joint_names, positions, velocities, efforts = cell.arm.joint_states()
        joints = JointState(name=joint_names, position=positions, velocity=velocities, effort=efforts)
        joints.header.stamp = stamp
        self.joint_pub.publish(joints)
        if self.tf_pub is not None:  # the moving links, at the joint states' rate and stamp
            moving = joint_transforms(self._arm_joints, cell.arm.link_poses(), movable=True)
            self.tf_pub.publish(self._tf_message(moving, stamp))
        self.scene_pub.publish(self._scene_markers(stamp))

    def _publish_frames_and_description(self) -> None:
        """Latched once: the static frames on /tf_static and the URDF on /robot_description."""
        cell = self.cell
        stamp = to_time_msg(cell.sim_time_ns * 1e-9)
        poses = cell.arm.link_poses()
        base_link = root_link(self._arm_joints)
        world_origin = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        base = relative(names.WORLD_FRAME, world_origin, base_link, poses[base_link])
        camera = camera_transforms(cell.camera.config.eye, cell.camera.rotation)
        self.description_pub.publish(String(data=robot_description(cell.arm.urdf_path, base, camera)))
        if self.tf_static_pub is not None:
            fixed = joint_transforms(self._arm_joints, poses, movable=False)
            self.tf_static_pub.publish(self._tf_message([base, *fixed, *camera], stamp))

    @staticmethod
    def _tf_message(transforms: list[FrameTransform], stamp):
        message = TFMessage()
        for transform in transforms:
            stamped = TransformStamped()
            stamped.header.stamp, stamped.header.frame_id = stamp, transform.parent
            stamped.child_frame_id = transform.child
            t, r = stamped.transform.translation, stamped.transform.rotation
            t.x, t.y, t.z = transform.translation
            r.x, r.y, r.z, r.w = transform.rotation
            message.transforms.append(stamped)
        return message

    def _camera_pose(self, stamp) -> PoseStamped:
        position, quaternion = self.cell.camera.pose
        return pose_stamped(*position, stamp=stamp, quaternion=quaternion)

    def _scene_markers(self, stamp) -> MarkerArray:
        clear = Marker(action=Marker.DELETEALL)
        clear.header.frame_id = names.WORLD_FRAME
        markers = [clear]
        for obj in self.cell.objects:
            (x, y, z), (qx, qy, qz, qw), _ = self.cell.object_box(obj)
            marker = Marker(ns=obj.shape, id=obj.object_id, type=MARKER_TYPES.get(obj.shape, Marker.CUBE),
                            action=Marker.ADD, text=obj.name)
            marker.header.stamp, marker.header.frame_id = stamp, names.WORLD_FRAME
            marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = float(x), float(y), float(z)
            o = marker.pose.orientation
            o.x, o.y, o.z, o.w = float(qx), float(qy), float(qz), float(qw)
            marker.scale.x, marker.scale.y, marker.scale.z = (float(v) for v in obj.scale)
            marker.color.r, marker.color.g, marker.color.b, marker.color.a = (float(v) for v in obj.colour)
            markers.append(marker)
        return MarkerArray(markers=markers)

    def on_shutdown(self) -> None:
        self._stop.set()
        self._worker.join(timeout=5.0)
        with self._lock:
            self.cell.close()


def main(args=None) -> int:
    return run_node(GraspSimNode, args, __doc__)


if __name__ == "__main__":
    main()
