"""Sim figures for `grasp_cell bench`: render, physics per grasp, sim-only attempts/s."""

from __future__ import annotations

import math
import statistics
import time

from .cell import CellConfig, GraspCell
from .outcome_study import execute


RENDER_TARGET_MS = 25.0


def _render_ms(cell: GraspCell, renders: int) -> list[float]:
    cell.render()  # the backdrop's one render is not a frame's cost
    times = []
    for _ in range(renders):
        start = time.perf_counter()
        cell.render()
        times.append(1e3 * (time.perf_counter() - start))
    return times


def bench_figures(attempts: int = 30, renders: int = 10, seed: int = 0) -> dict:
    """Scripted grasps at object centres in a default 8-object scene, one core, no ROS."""
    whole_scene = GraspCell(CellConfig(seed=seed, static_backdrop=False))
    cell = GraspCell(CellConfig(seed=seed))
    whole_ms, render_ms = [], []
    for _ in range(2):  # interleaved, so both see the same load
        whole_ms += _render_ms(whole_scene, renders // 2)
        render_ms += _render_ms(cell, renders // 2)
    whole_scene.close()
    physics_ms, attempt_s, successes = [], [], 0
    for i in range(attempts):
        obj = cell.objects[i % len(cell.objects)]
        (x, y, z), _ = cell.object_pose(obj)
        start = time.perf_counter()
        outcome = cell.grasp(x, y, z + obj.scale[2] / 2, math.pi / 4 * (i % 4))
        physics_done = time.perf_counter()
        cell.render()  # an attempt is not done until s' is seen
        attempt_s.append(time.perf_counter() - start)
        physics_ms.append(1e3 * (physics_done - start))
        successes += outcome.success
    cell.close()
    rate = attempts / sum(attempt_s)
    return {
        "sim_render_ms_640x480": {"value": round(statistics.median(render_ms), 2), "reference": RENDER_TARGET_MS,
                                  "comparison": "<=", "ok": statistics.median(render_ms) <= RENDER_TARGET_MS,
                                  "reference_note": "target for one 640x480 RGB-D frame (objects over the static "
                                                    "backdrop: grasp_sim_node.backdrop)"},
        "sim_render_ms_640x480_whole_scene": {
            "value": round(statistics.median(whole_ms), 2),
            "speedup_of_backdrop": round(statistics.median(whole_ms) / statistics.median(render_ms), 1),
            "reference": 70.0, "reference_note": "the same frame drawing table and arm every time "
                                                 "(static_backdrop false); 70 ms: the design's measurement, docs/performance.md"},
        "sim_physics_ms_per_grasp": {"value": round(statistics.median(physics_ms), 2), "reference": 60.0,
                                     "reference_note": "the design's measurement of a 360-step Panda grasp with 8 "
                                                       "objects, docs/performance.md"},
        "sim_only_grasp_attempts_per_s": {"value": round(rate, 2), "reference": 3.0,
                                          "reference_note": "target: >= 3 scripted grasp attempts/s with the s' "
                                                            "render, one core"},
        "sim_scripted_grasp_success": {"value": round(successes / attempts, 3), "attempts": attempts},
    }


def replayed_actions_per_s(actions, seed: int = 0, untimed_before: int = 0, expected_successes=None) -> dict:
    """The sim alone executing a learning cell's own commands: `actions` is (primitive, x, y, z, yaw) in the order
    the cell sent them from its first, each run on a default scene of `seed` with its s' render, no ROS; the first
    `untimed_before` are executed but not timed. Begun where the cell's sim began, the replay is the cell's own
    physics: the same scene, command for command (`expected_successes`, the cell's outcomes of all `actions`,
    counts how many it reproduced). The cell's primitives cost more than scripted grasps at object centres
    (pushes, grasps at cells a policy chose, the settles and resets they bring), so this is the sim's own rate on
    the very work the cell did."""
    cell = GraspCell(CellConfig(seed=seed))
    physics_s, total_s, reproduced = 0.0, 0.0, 0
    try:
        for k, command in enumerate(actions):
            start = time.perf_counter()
            outcome = execute(cell, command)
            physics_done = time.perf_counter()
            cell.render()
            if k >= untimed_before:
                physics_s += physics_done - start
                total_s += time.perf_counter() - start
            if expected_successes is not None:
                reproduced += bool(outcome.success) == bool(expected_successes[k])
    finally:
        cell.close()
    count = len(actions) - untimed_before
    figures = {"actions_per_s": round(count / total_s, 2) if total_s else None,
               "physics_ms_per_action": round(1e3 * physics_s / count, 2) if count > 0 else None, "actions": count}
    if expected_successes is not None:
        figures["outcomes_as_in_the_cell"] = f"{reproduced} of {len(actions)}"
    return figures
