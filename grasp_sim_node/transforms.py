"""The cell's frames tree and the robot description (pure: no PyBullet, no ROS).

Frames (msgs_doc/grasp_sim_node.md draws the tree):
- `world` -> `panda_link0` (the arm's base where the sim placed it), then the arm's links as the
  URDF chains them: movable joints on /tf, fixed joints on /tf_static.
- `world` -> `camera_link` (x forward along the view, z up: the ROS body convention), then
  `camera_{color,depth}_frame` (at the link) and `camera_{color,depth}_optical_frame` (z forward,
  x right, y down). Colour and depth are registered: both optical frames are one pose, and the
  images name `camera_color_optical_frame`.

The URDF published on /robot_description is the one the sim loads (pybullet_data's Panda), with
its mesh paths made absolute file:// URIs of the meshes the sim uses, a `world` link fixed to the
base, and the camera's links and fixed joints, so robot_state_publisher rebuilds the same tree
from it and /joint_states.
"""

from __future__ import annotations

import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cell_contract.geometry import quaternion_to_matrix, rotation_to_quaternion
from cell_contract.names import CAMERA_OPTICAL_FRAME, WORLD_FRAME

CAMERA_LINK = "camera_link"
CAMERA_COLOR_FRAME = "camera_color_frame"
CAMERA_DEPTH_FRAME = "camera_depth_frame"
CAMERA_COLOR_OPTICAL_FRAME = CAMERA_OPTICAL_FRAME  # the frame the images and camera infos name
CAMERA_DEPTH_OPTICAL_FRAME = "camera_depth_optical_frame"
# Optical axes (x right, y down, z forward) as columns in the body frame (x forward, y left, z up).
BODY_TO_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class FrameTransform:
    """Pose of `child` in `parent`: translation (m) and quaternion (x, y, z, w)."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]


@dataclass(frozen=True)
class LinkJoint:
    """A URDF joint: which link it hangs on which, and whether it moves."""

    name: str
    kind: str  # revolute | continuous | prismatic | fixed | ...
    parent: str
    child: str

    @property
    def movable(self) -> bool:
        return self.kind != "fixed"


def _pose_matrix(translation, rotation) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3] = quaternion_to_matrix(*rotation)
    matrix[:3, 3] = translation
    return matrix


def _transform(parent: str, child: str, matrix: np.ndarray) -> FrameTransform:
    return FrameTransform(parent, child, tuple(float(v) for v in matrix[:3, 3]),
                          tuple(float(v) for v in rotation_to_quaternion(matrix[:3, :3])))


def relative(parent: str, parent_pose, child: str, child_pose) -> FrameTransform:
    """`child` in `parent` from both poses in one common frame; a pose is (translation, quaternion)."""
    parent_matrix, child_matrix = _pose_matrix(*parent_pose), _pose_matrix(*child_pose)
    return _transform(parent, child, np.linalg.inv(parent_matrix) @ child_matrix)


def joint_transforms(joints: list[LinkJoint], link_poses: dict, movable: bool) -> list[FrameTransform]:
    """Parent link -> child link of every movable (or every fixed) joint, from world poses of the links."""
    return [relative(j.parent, link_poses[j.parent], j.child, link_poses[j.child])
            for j in joints if j.movable == movable]


def camera_transforms(eye, optical_rotation: np.ndarray) -> list[FrameTransform]:
    """The camera's static frames: world -> camera_link -> {colour, depth} frame -> optical frame."""
    link = np.eye(4)
    link[:3, :3] = np.asarray(optical_rotation, dtype=float) @ BODY_TO_OPTICAL.T
    link[:3, 3] = np.asarray(eye, dtype=float)
    optical = np.eye(4)
    optical[:3, :3] = BODY_TO_OPTICAL
    identity = np.eye(4)
    return [
        _transform(WORLD_FRAME, CAMERA_LINK, link),
        _transform(CAMERA_LINK, CAMERA_COLOR_FRAME, identity),
        _transform(CAMERA_COLOR_FRAME, CAMERA_COLOR_OPTICAL_FRAME, optical),
        _transform(CAMERA_LINK, CAMERA_DEPTH_FRAME, identity),
        _transform(CAMERA_DEPTH_FRAME, CAMERA_DEPTH_OPTICAL_FRAME, optical),
    ]


def urdf_joints(urdf_text: str) -> list[LinkJoint]:
    root = ElementTree.fromstring(urdf_text)
    return [LinkJoint(j.get("name"), j.get("type"), j.find("parent").get("link"), j.find("child").get("link"))
            for j in root.findall("joint")]


def root_link(joints: list[LinkJoint]) -> str:
    """The link no joint hangs on another: the robot's base."""
    children = {j.child for j in joints}
    return next(j.parent for j in joints if j.parent not in children)


def _rpy(rotation) -> str:
    matrix = quaternion_to_matrix(*rotation)
    pitch = float(np.arcsin(np.clip(-matrix[2, 0], -1.0, 1.0)))
    if abs(matrix[2, 0]) < 1.0 - 1e-9:
        roll = float(np.arctan2(matrix[2, 1], matrix[2, 2]))
        yaw = float(np.arctan2(matrix[1, 0], matrix[0, 0]))
    else:  # gimbal lock: fold the roll into the yaw
        roll, yaw = 0.0, float(np.arctan2(-matrix[0, 1], matrix[1, 1]))
    return _numbers((roll, pitch, yaw))


def _numbers(values) -> str:
    return " ".join(f"{float(v) + 0.0:.12g}" for v in values)  # + 0.0: no "-0" in the text


def _fixed_joint(robot: ElementTree.Element, transform: FrameTransform) -> None:
    joint = ElementTree.SubElement(robot, "joint", name=f"{transform.parent}_to_{transform.child}", type="fixed")
    ElementTree.SubElement(joint, "parent", link=transform.parent)
    ElementTree.SubElement(joint, "child", link=transform.child)
    ElementTree.SubElement(joint, "origin", xyz=_numbers(transform.translation),
                           rpy=_rpy(transform.rotation))


def robot_description(urdf_path: Path, base: FrameTransform, camera: list[FrameTransform]) -> str:
    """The sim's URDF with absolute mesh URIs, `world` fixed to the base, and the camera frames."""
    urdf_path = Path(urdf_path)
    robot = ElementTree.fromstring(urdf_path.read_text())
    for mesh in robot.iter("mesh"):
        filename = mesh.get("filename", "")
        # PyBullet reads package://X as X beside the URDF: say where that is for other tools.
        relative_path = filename[len("package://"):] if filename.startswith("package://") else filename
        if "://" not in relative_path and not relative_path.startswith("/"):
            mesh.set("filename", (urdf_path.parent / relative_path).resolve().as_uri())
    links = {link.get("name") for link in robot.findall("link")}
    for name in [WORLD_FRAME] + [t.child for t in camera]:
        if name not in links:
            ElementTree.SubElement(robot, "link", name=name)
    for transform in [base] + camera:
        _fixed_joint(robot, transform)
    ElementTree.indent(robot)
    return '<?xml version="1.0"?>\n' + ElementTree.tostring(robot, encoding="unicode") + "\n"
