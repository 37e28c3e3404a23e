"""Per-setting outcome files of protocol.md: the scripted study by ../physics-steps/measure.py's procedure, and the
learning cells' replayed commands. A file already written is kept, so a run resumes.

Run from the repository root: `python results/physics-primitives/measure.py [SETTING ...] [study|replay]`.
"""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

from cell_contract.files import atomic_write_json
from cell_contract.run_tables import OUTCOMES_CSV, commands, read_table
from grasp_sim_node.cell import CellConfig, GraspCell
from grasp_sim_node.outcome_study import execute

HERE = Path(__file__).resolve().parent
REFERENCE = {"empty_close_skips_lift": False, "push_retreat": True}  # today's defaults
SETTINGS = {
    "reference": REFERENCE,
    "empty_lift": dict(REFERENCE, empty_close_skips_lift=True),
    "no_retreat": dict(REFERENCE, push_retreat=False),
    "both": {"empty_close_skips_lift": True, "push_retreat": False},
}
REPLAYED_RUNS = {seed: HERE.parent / "executor-check" / "runs" / f"builtin-seed{seed}" for seed in (0, 1, 2)}
REPLAYED_ACTIONS = 265


def commands_of(run: Path, count: int) -> list[tuple[str, float, float, float, float]]:
    """The first `count` executed commands of a run, from its outcomes.csv."""
    return commands([r for r in read_table(run / OUTCOMES_CSV) if r["executed"] == "1"][:count])


def replay(changes: dict, seed: int, commands, offset_m: float = 0.0) -> dict:
    """The commands in order on a default scene of `seed`, each `offset_m` further along x: outcome counts and CPU
    time per action. A micrometre offset changes no physics that matters and shows how far the replay's outcomes
    spread by chaos alone: replayed commands act on a scene that drifts from the one they were chosen for."""
    counts = dict(grasps=0, grasp_successes=0, pushes=0, pushes_moved=0, objects_removed=0)
    cell = GraspCell(CellConfig(seed=seed, **changes))
    start = time.process_time()
    try:
        for primitive, x, y, z, yaw in commands:
            outcome = execute(cell, (primitive, x + offset_m, y, z, yaw))
            grasp = primitive == "grasp"
            counts["grasps" if grasp else "pushes"] += outcome.executed
            counts["grasp_successes" if grasp else "pushes_moved"] += bool(outcome.success)
            counts["objects_removed"] += outcome.objects_removed
    finally:
        cell.close()
    cpu_s = time.process_time() - start
    return dict(counts, actions=len(commands), cpu_s=round(cpu_s, 3),
                cpu_ms_per_action=round(1e3 * cpu_s / max(1, len(commands)), 1))


def study(names: list[str]) -> None:
    spec = importlib.util.spec_from_file_location("physics_steps_measure", HERE.parent / "physics-steps" / "measure.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.SETTINGS, module.HERE = SETTINGS, HERE
    module.main(list(names))


def replays(names: list[str], runs: dict[int, Path] = REPLAYED_RUNS, folder: str = "seeds") -> None:
    """A name `reference+K` is the reference with every command K micrometres along x (`replay`'s offset)."""
    for name in names:
        setting, _, micrometres = name.partition("+")
        for seed, run in runs.items():
            path = HERE / folder / name / f"replay-{run.name}.json"
            if path.exists():
                continue
            result = replay(SETTINGS[setting], seed, commands_of(run, REPLAYED_ACTIONS), 1e-6 * int(micrometres or 0))
            atomic_write_json(path, dict(setting=name, run=run.name, seed=seed, **result, changes=SETTINGS[setting],
                                         offset_um=int(micrometres or 0)))
            print(name, run.name, result, flush=True)


SECOND = HERE / "second"  # protocol.md's addendum: fresh seeds and runs
SECOND_SEEDS = list(range(124, 148))
SECOND_RUNS = {seed: HERE.parent / "executor-check" / "runs" / f"external-seed{seed}" for seed in (0, 1, 2)}
SECOND_OFFSETS_UM = (0, 1, 2, 3, 4)


def second_study(names: list[str]) -> None:
    spec = importlib.util.spec_from_file_location("physics_steps_measure", HERE.parent / "physics-steps" / "measure.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.SETTINGS, module.HERE, module.SEEDS = SETTINGS, SECOND, SECOND_SEEDS
    module.main(list(names))


def second_replays(names: list[str], offsets=SECOND_OFFSETS_UM) -> None:
    """Realization (offset), run, setting, innermost last: the machine's drift falls on every setting alike."""
    for offset in offsets:
        for seed, run in SECOND_RUNS.items():
            commands = commands_of(run, REPLAYED_ACTIONS)
            for name in names:
                path = SECOND / "replays" / name / f"replay-{run.name}-{offset}um.json"
                if path.exists():
                    continue
                result = replay(SETTINGS[name], seed, commands, 1e-6 * offset)
                atomic_write_json(path, dict(setting=name, run=run.name, seed=seed, offset_um=offset, **result,
                                             changes=SETTINGS[name]))
                print(name, run.name, offset, result, flush=True)


if __name__ == "__main__":
    if sys.argv[1:2] == ["second"]:  # second [study|replay] [offsets=0,2,4]
        args = sys.argv[2:]
        offsets = next((tuple(int(v) for v in a[8:].split(",")) for a in args if a.startswith("offsets=")),
                       SECOND_OFFSETS_UM)
        if "replay" in args or "study" not in args:
            second_replays(list(SETTINGS), offsets)
        if "study" in args or "replay" not in args:
            second_study(list(SETTINGS))
        sys.exit(0)
    args = sys.argv[1:]
    parts = [a for a in args if a in ("study", "replay")] or ["study", "replay"]
    names = [a for a in args if a not in ("study", "replay")] or list(SETTINGS)
    if "replay" in parts:
        replays(names)
    if "study" in parts:
        study(names)
