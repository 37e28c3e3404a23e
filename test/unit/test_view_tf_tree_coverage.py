"""The viewer's pure parts: the TF tree composed into world, and what it says about missing or silent topics."""

import math

import numpy as np
import pytest

from cell_contract import names
from grasp_cell.view.coverage import TopicCoverage, missing_lines
from grasp_cell.view.tf_tree import FrameTree

QUARTER_TURN_Z = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))


def test_a_chain_of_frames_is_composed_into_world():
    tree = FrameTree("world")
    tree.update("world", "base", (1.0, 0.0, 0.0), QUARTER_TURN_Z)
    tree.update("/base", "hand", (1.0, 0.0, 0.5), (0.0, 0.0, 0.0, 1.0))  # a leading slash names the same frame
    poses = tree.poses()
    np.testing.assert_allclose(poses["base"].translation, (1.0, 0.0, 0.0))
    # base is turned a quarter about z: its x axis is world's y
    np.testing.assert_allclose(poses["hand"].translation, (1.0, 1.0, 0.5), atol=1e-12)
    np.testing.assert_allclose(np.abs(poses["hand"].quaternion), np.abs(QUARTER_TURN_Z), atol=1e-12)


def test_frames_that_do_not_reach_world_are_left_out():
    tree = FrameTree("world")
    tree.update("odom", "base", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))  # odom never reaches world
    tree.update("a", "b", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    tree.update("b", "a", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))  # a loop
    tree.update("world", "camera", (0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))
    assert set(tree.poses()) == {"camera"}
    assert tree.frames == ["a", "b", "base", "camera"]


def test_missing_topics_are_said_per_cell_with_what_is_not_shown():
    coverage = TopicCoverage()
    coverage.logged("cell_0", names.HEIGHTMAP_COLOR)
    topics = (names.HEIGHTMAP_COLOR, names.Q_MAPS, names.TF)
    missing = coverage.missing(["cell_0", "cell_1"], topics)
    assert missing == {"cell_0": [names.Q_MAPS], "cell_1": [names.HEIGHTMAP_COLOR, names.Q_MAPS]}  # /tf is optional
    assert missing_lines(missing, "bag: ")[0] == "bag: cell_0: no messages on /policy/q_maps (Q maps)"


def test_a_topic_that_goes_silent_is_said_once_until_it_speaks_again():
    now = [100.0]
    coverage = TopicCoverage(clock=lambda: now[0])
    coverage.logged("", names.COLOR_IMAGE)
    assert coverage.newly_silent(5.0, {names.COLOR_IMAGE}) == []
    now[0] = 106.0
    assert coverage.newly_silent(5.0, {names.COLOR_IMAGE}) == [("", names.COLOR_IMAGE, pytest.approx(6.0))]
    assert coverage.newly_silent(5.0, {names.COLOR_IMAGE}) == []  # said once
    coverage.logged("", names.COLOR_IMAGE)
    now[0] = 112.0
    assert len(coverage.newly_silent(5.0, {names.COLOR_IMAGE})) == 1
    assert coverage.rejected("", names.COLOR_IMAGE, "bad") and not coverage.rejected("", names.COLOR_IMAGE, "bad")
