"""The study's pairing: with one sim seed, the n-th scene is the same whatever the policy does.

Scene draws use the sim's random generator only at a reset, never in a grasp or a push, so two agents with the
same seed see the same scene sequence; a better agent clears scenes sooner and so sees more of it. Checked on
the object sets and targets of the study's protocol (results/study-v2/protocol.yaml), with a grasp rule that
lifts objects against one that only misses.
"""

from pathlib import Path

import numpy as np
import pytest

from grasp_cell.study.protocol import load_protocol
from grasp_sim_node.cell import CellConfig, GraspCell

PROTOCOL = Path(__file__).resolve().parents[2] / "results" / "study-v2" / "protocol.yaml"
SCENES = 3


def _tasks():
    protocol = load_protocol(PROTOCOL)
    tasks = {}
    for shift in protocol.protocols.values():
        for sim in (shift.pre, shift.post):
            key = (sim["object_set"], sim.get("target_shape", ""))
            tasks[key] = key
    return sorted(tasks)


def _scene(cell: GraspCell) -> list[tuple]:
    return [(o.shape, o.name, *np.round(cell.object_pose(o)[0], 5)) for o in cell.objects]


def _scenes(object_set: str, target: str, lift: bool) -> list[list[tuple]]:
    cell = GraspCell(CellConfig(seed=1004, num_objects=4, object_set=object_set, target_shape=target, max_failures=2))
    try:
        scenes = [_scene(cell)]
        for _ in range(60):
            if lift and cell.objects:  # grasp the first object at its centre: lifts, clears scenes sooner
                (x, y, z), _ = cell.object_pose(cell.objects[0])
                outcome = cell.grasp(x, y, z + 0.01, 0.0)
            else:  # an empty corner of the workspace: never lifts, resets after max_failures
                outcome = cell.grasp(0.30, -0.20, 0.0, 0.0)
            if outcome.scene_reset:
                scenes.append(_scene(cell))
            if len(scenes) > SCENES:
                break
        return scenes
    finally:
        cell.close()


@pytest.mark.parametrize("object_set, target", _tasks())
def test_the_scene_sequence_does_not_depend_on_the_actions(object_set, target):
    lifting, missing = _scenes(object_set, target, True), _scenes(object_set, target, False)
    assert len(lifting) > SCENES and len(missing) > SCENES
    assert lifting[:SCENES + 1] == missing[:SCENES + 1]
