"""Steps and CPU time of each phase of a learning cell's own commands, replayed in the sim alone.

Run from the repository root:
`python results/physics-primitives/cell_phases.py RUN_DIR [FIRST LAST] ['{"cell_config_field": value}']`.
Reads RUN_DIR/outcomes.csv (the commands in the order the cell sent them), replays executed actions FIRST..LAST
(default 0-265, the bench's timed window) on a default scene of the run's seed 0 with ../physics-steps/phases.py's
counters, and prints each phase's steps, CPU ms and IK solutions per grasp and per push, with the grasps split by
how their close ended (an object between the fingers, or the fingers fully closed on nothing).
"""

from __future__ import annotations

import collections
import importlib.util
import json
import sys
from pathlib import Path


from grasp_sim_node import arm as arm_module
from grasp_sim_node.cell import FULLY_CLOSED_OPENING, CellConfig, GraspCell
from measure import commands_of

HERE = Path(__file__).resolve().parent


def _phases():
    spec = importlib.util.spec_from_file_location("physics_steps_phases", HERE.parent / "physics-steps" / "phases.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(argv: list[str]) -> None:
    run = Path(argv[0])
    first, last = (int(argv[1]), int(argv[2])) if len(argv) >= 3 else (0, 265)
    changes = json.loads(argv[3]) if len(argv) >= 4 else {}
    commands = commands_of(run, last)[first:]
    phases = _phases()
    phases._instrument()
    closes = collections.Counter()
    set_fingers = arm_module.PandaArm.set_fingers

    def watched_set_fingers(arm, opening, steps, step_fn, **kwargs):
        taken = set_fingers(arm, opening, steps, step_fn, **kwargs)
        if opening == 0.0 and steps > 0:  # a grasp's close: how it ended, before the lift
            closed = arm.finger_opening() <= FULLY_CLOSED_OPENING
            objects = arm.touches_any(o.body for o in cell.objects)
            closes["fully closed, touching no object" if closed and not objects else
                   "fully closed, touching an object" if closed else "on an object"] += 1
        return taken

    arm_module.PandaArm.set_fingers = watched_set_fingers

    cell = GraspCell(CellConfig(seed=0, **changes))
    counts = collections.Counter()
    try:
        for primitive, x, y, z, yaw in commands:
            if primitive == "grasp":
                outcome = cell.grasp(x, y, z, yaw)
                counts["grasp"] += 1
                counts["grasp success"] += bool(outcome.success)
            else:
                outcome = cell.push(x, y, z, yaw)
                counts["push"] += 1
                counts["push moved"] += bool(outcome.success)
    finally:
        cell.close()
    print(f"{run}: actions {first}-{last}, changes {changes}: {dict(counts)}; the closes: {dict(closes)}")
    phases.print_phase_tables(counts)


if __name__ == "__main__":
    main(sys.argv[1:])
