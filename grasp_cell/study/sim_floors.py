"""Grasp success of the floors and the oracle on the sim core alone (no DDS, no learner): a quick check
that an object set separates them before anything is trained on it.

    python -m grasp_cell.study.sim_floors [--grasps 60] [--objects 10] [--object-set blocks] [--seeds 200 201 202]

The same rules as scripted_policy_node (`scripted_policy_node.floors`): `random` and `heuristic` on the
depth heightmap the heightmap node would make of the frame, `oracle` on the boxes the scene markers
carry. Each seed is one cell, running its share of the grasps through the scenes it resets itself
(cleared, or 10 failed actions in a row). Prints JSON: per policy the successes, the rate with a
95 % Wilson interval over grasps, and the double lifts. `grasp_cell evaluate` is the benchmark; this
is its sanity check.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
from tqdm import tqdm

from cell_contract.grid import HeightmapGrid
from cell_contract.shapes import OBJECT_SETS
from grasp_sim_node.cell import CellConfig, GraspCell
from heightmap_node.projection import CameraPose, Projector
from scripted_policy_node.floors import ObjectBox, heuristic_grasp, oracle_grasp, random_grasp

POLICIES = ("random", "heuristic", "oracle")
RESOLUTION_M = 0.002


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial rate (sound at rates near 0 or 1, unlike mean +- 2 se)."""
    if trials == 0:
        return (0.0, 1.0)
    rate = successes / trials
    centre = (rate + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(rate * (1 - rate) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return (max(0.0, centre - half), min(1.0, centre + half))


def grasps_of(policy: str, seed: int, grasps: int, objects: int, object_set: str, progress) -> list[tuple[bool, bool]]:
    """(success, double lift) of `grasps` grasps by `policy` in one cell seeded `seed`."""
    cell = GraspCell(CellConfig(seed=seed, num_objects=objects, object_set=object_set, max_failed_actions=10))
    grid = HeightmapGrid(cell.config.workspace, RESOLUTION_M)
    projector = Projector(grid)
    rng = np.random.default_rng(seed)
    failed_on: set[int] = set()
    results = []
    try:
        for _ in range(grasps):
            if policy == "oracle":
                boxes = [ObjectBox(*cell.object_box(o)) for o in cell.objects]
                x, y, z, yaw, picked = oracle_grasp(boxes, [o.object_id for o in cell.objects], failed_on,
                                                      cell.config.workspace)
            else:
                rgb, depth = cell.render()
                position, quaternion = cell.camera.pose
                _, heights = projector.heightmaps(rgb, depth, cell.camera.intrinsics,
                                                  CameraPose.from_arrays(position, quaternion))
                if policy == "random":
                    row, col, yaw = random_grasp(heights, rng)
                else:
                    row, col, yaw = heuristic_grasp(heights, grid.resolution)
                x, y = grid.cell_center(row, col)
                z = float(np.nan_to_num(heights[row, col], nan=0.0)) + grid.workspace.z_min
            outcome = cell.grasp(float(x), float(y), float(z), float(yaw))
            if policy == "oracle":
                failed_on = set() if outcome.success or outcome.scene_reset else failed_on | {picked}
            results.append((outcome.success, outcome.double_lift))
            progress.update(1)
    finally:
        cell.close()
    return results


def measure(policies, grasps: int, objects: int, object_set: str, seeds) -> dict:
    shares = [grasps // len(seeds) + (i < grasps % len(seeds)) for i in range(len(seeds))]
    report = {"object_set": object_set, "objects": objects, "seeds": list(seeds), "grasps": grasps, "policies": {}}
    with tqdm(total=grasps * len(policies), desc="grasps", unit="grasp") as progress:
        for policy in policies:
            results = [r for seed, share in zip(seeds, shares)
                       for r in grasps_of(policy, seed, share, objects, object_set, progress)]
            successes = sum(s for s, _ in results)
            low, high = wilson_interval(successes, len(results))
            report["policies"][policy] = {"successes": successes, "grasps": len(results),
                                          "grasp_success": round(successes / len(results), 4),
                                          "ci95": [round(low, 4), round(high, 4)],
                                          "double_lifts": sum(d for _, d in results)}
    return report


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m grasp_cell.study.sim_floors", description=__doc__.split("\n")[0])
    parser.add_argument("--policies", nargs="+", choices=POLICIES, default=list(POLICIES))
    parser.add_argument("--grasps", type=int, default=60, help="grasps per policy, spread over the seeds (default 60)")
    parser.add_argument("--objects", type=int, default=10, help="objects per scene (default 10)")
    parser.add_argument("--object-set", default="blocks", choices=OBJECT_SETS)
    parser.add_argument("--seeds", type=int, nargs="+", default=[200, 201, 202], help="one cell each (default 200 201 202)")
    args = parser.parse_args(argv)
    if args.grasps < 1:
        parser.error("--grasps must be >= 1")
    print(json.dumps(measure(args.policies, args.grasps, args.objects, args.object_set, args.seeds), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
