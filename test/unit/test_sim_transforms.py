"""The frames tree and the URDF of the sim (pure core, no ROS): the transforms taken from
PyBullet's link states agree with forward kinematics of the published URDF at the published
joint positions, which is what robot_state_publisher computes from /robot_description and
/joint_states."""

import math
import xml.etree.ElementTree as ElementTree
from pathlib import Path
from urllib.parse import unquote, urlparse

import numpy as np
import pybullet as p
import pytest

from cell_contract import names
from cell_contract.geometry import quaternion_to_matrix
from grasp_sim_node.arm import ARM_JOINTS, FINGER_JOINTS
from grasp_sim_node.cell import CellConfig, GraspCell
from grasp_sim_node.transforms import (
    camera_transforms, joint_transforms, relative, robot_description, root_link, urdf_joints,
)

WORLD_ORIGIN = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))


@pytest.fixture(scope="module")
def cell():
    cell = GraspCell(CellConfig(num_objects=1, seed=3))
    yield cell
    cell.close()


def matrix(transform) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = quaternion_to_matrix(*transform.rotation)
    m[:3, 3] = transform.translation
    return m


def rpy_matrix(roll, pitch, yaw) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def urdf_joint_matrix(joint: ElementTree.Element, position: float) -> np.ndarray:
    """Parent link -> child link of one URDF joint at `position` (the URDF spec's kinematics)."""
    origin = joint.find("origin")
    xyz = [float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()]
    rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rpy_matrix(*rpy), xyz
    axis_element = joint.find("axis")
    axis = np.array([float(v) for v in axis_element.get("xyz").split()]) if axis_element is not None else np.zeros(3)
    motion = np.eye(4)
    if joint.get("type") in ("revolute", "continuous"):
        k = axis / np.linalg.norm(axis)
        skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        motion[:3, :3] = np.eye(3) + math.sin(position) * skew + (1 - math.cos(position)) * skew @ skew
    elif joint.get("type") == "prismatic":
        motion[:3, 3] = axis * position
    return m @ motion


def description_of(cell) -> str:
    poses = cell.arm.link_poses()
    base_link = root_link(urdf_joints(cell.arm.urdf_path.read_text()))
    assert base_link == "panda_link0"
    base = relative(names.WORLD_FRAME, WORLD_ORIGIN, base_link, poses[base_link])
    return robot_description(cell.arm.urdf_path, base, camera_transforms(cell.camera.config.eye, cell.camera.rotation))


def test_link_state_transforms_equal_urdf_forward_kinematics(cell):
    rng = np.random.default_rng(0)
    robot = ElementTree.fromstring(description_of(cell))
    by_name = {j.get("name"): j for j in robot.findall("joint")}
    joints = urdf_joints(cell.arm.urdf_path.read_text())
    for _ in range(5):  # random arm configurations within the limits, fingers anywhere in their travel
        for joint in ARM_JOINTS:
            low, high = p.getJointInfo(cell.arm.body, joint, physicsClientId=cell.client)[8:10]
            p.resetJointState(cell.arm.body, joint, rng.uniform(low, high), physicsClientId=cell.client)
        for joint in FINGER_JOINTS:
            p.resetJointState(cell.arm.body, joint, rng.uniform(0.0, 0.04), physicsClientId=cell.client)
        names_, positions, _, _ = cell.arm.joint_states()
        position_of = dict(zip(names_, positions))
        poses = cell.arm.link_poses()
        for movable in (True, False):
            for transform, joint in zip(joint_transforms(joints, poses, movable),
                                        [j for j in joints if j.movable == movable]):
                expected = urdf_joint_matrix(by_name[joint.name], position_of.get(joint.name, 0.0))
                np.testing.assert_allclose(matrix(transform), expected, atol=2e-5, err_msg=joint.name)
    cell.arm.go_home()


def test_description_joints_are_the_joint_states_and_meshes_exist(cell):
    robot = ElementTree.fromstring(description_of(cell))
    movable = [j.get("name") for j in robot.findall("joint") if j.get("type") != "fixed"]
    assert movable == cell.arm.joint_names  # the order of /joint_states too
    links = {link.get("name") for link in robot.findall("link")}
    for joint in robot.findall("joint"):
        assert joint.find("parent").get("link") in links and joint.find("child").get("link") in links
    children = [j.find("child").get("link") for j in robot.findall("joint")]
    roots = links - set(children)
    assert roots == {names.WORLD_FRAME}, roots  # one tree, rooted at world
    meshes = [m.get("filename") for m in robot.iter("mesh")]
    assert meshes and all(m.startswith("file://") for m in meshes)
    for mesh in meshes:
        assert Path(unquote(urlparse(mesh).path)).is_file(), mesh


def test_camera_frames_compose_to_the_published_camera_pose(cell):
    frames = {t.child: t for t in camera_transforms(cell.camera.config.eye, cell.camera.rotation)}
    chain = [frames["camera_link"], frames["camera_color_frame"], frames[names.CAMERA_OPTICAL_FRAME]]
    world_to_optical = matrix(chain[0]) @ matrix(chain[1]) @ matrix(chain[2])
    position, quaternion = cell.camera.pose
    np.testing.assert_allclose(world_to_optical[:3, 3], position, atol=1e-9)
    np.testing.assert_allclose(world_to_optical[:3, :3], quaternion_to_matrix(*quaternion), atol=1e-9)
    depth = matrix(frames["camera_link"]) @ matrix(frames["camera_depth_frame"]) @ matrix(frames["camera_depth_optical_frame"])
    np.testing.assert_allclose(depth, world_to_optical, atol=1e-9)  # registered: one optical pose
    # camera_link follows the body convention: its x axis is the optical z (the view direction)
    np.testing.assert_allclose(matrix(chain[0])[:3, 0], world_to_optical[:3, 2], atol=1e-9)
    # looking straight down at the table, the image top towards world +x
    np.testing.assert_allclose(world_to_optical[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)


def test_description_reloads_in_pybullet(cell, tmp_path):
    """The published URDF is a URDF the sim itself can load, meshes and all."""
    path = tmp_path / "robot_description.urdf"
    path.write_text(description_of(cell).replace("file://", ""))
    client = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
        joint_names = [p.getJointInfo(body, j, physicsClientId=client)[1].decode()
                       for j in range(p.getNumJoints(body, physicsClientId=client))
                       if p.getJointInfo(body, j, physicsClientId=client)[2] != p.JOINT_FIXED]
        assert joint_names == cell.arm.joint_names
    finally:
        p.disconnect(client)
