"""The acceptance rule of protocol.md applied to the per-seed files; prints the README's table, writes summary.json.

Run from the repository root: `python results/physics-steps/analyse.py`.
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

from cell_contract.files import atomic_write_json
from grasp_sim_node.outcome_study import wilson_interval

HERE = Path(__file__).resolve().parent
SEED_SETS = {"all 24 seeds (100-123)": range(100, 124), "seeds 100-107": range(100, 108)}
T_95 = {7: 2.365, 23: 2.069}  # two-sided Student t for n - 1 degrees of freedom


def load(setting: str) -> dict[int, dict]:
    return {r["seed"]: r for r in (json.loads(f.read_text()) for f in (HERE / "seeds" / setting).glob("seed-*.json"))}


def pooled(rows: list[dict]) -> dict:
    grasps, hits = sum(r["grasps"] for r in rows), sum(r["grasp_successes"] for r in rows)
    pushes, moved = sum(r["pushes"] for r in rows), sum(r["pushes_moved"] for r in rows)
    return {"grasps": grasps, "grasp_success": hits / grasps, "grasp_ci95": wilson_interval(hits, grasps),
            "pushes": pushes, "pushes_moved": moved, "push_moved": moved / pushes, "push_ci95": wilson_interval(moved, pushes),
            "cpu_ms_per_action": 1e3 * sum(r["cpu_s"] for r in rows) / (grasps + pushes)}


def paired(reference: list[dict], candidate: list[dict]) -> tuple[float, float]:
    """Mean per-seed difference of grasp success (points) and its 95 % t half-width."""
    diffs = [100 * (c["grasp_successes"] / c["grasps"] - r["grasp_successes"] / r["grasps"])
             for r, c in zip(reference, candidate)]
    return statistics.mean(diffs), T_95[len(diffs) - 1] * statistics.stdev(diffs) / len(diffs) ** 0.5


def table_row(name: str, fig: dict, ref: dict, inside: tuple[bool, bool], mean: float, half: float,
              extra_cells: tuple[str, ...] = ()) -> str:
    """One setting's row: grasp success and moving pushes with their intervals, the paired difference, any extra
    cells, CPU per action against the reference's, and the verdict."""
    lo, hi = fig["grasp_ci95"]
    plo, phi = fig["push_ci95"]
    verdict = "" if name == "reference" else ("**yes**" if all(inside) else
                                              f"no ({'grasps' if not inside[0] else ''}{' pushes' if not inside[1] else ''})")
    cells = [f"{name}", f"{100 * fig['grasp_success']:.1f} % of {fig['grasps']} ({100 * lo:.1f}-{100 * hi:.1f})",
             f"{fig['pushes_moved']} / {fig['pushes']} = {100 * fig['push_moved']:.1f} % ({100 * plo:.1f}-{100 * phi:.1f})",
             "" if name == "reference" else f"{mean:+.1f} ± {half:.1f} points", *extra_cells,
             f"{fig['cpu_ms_per_action']:.1f} ms ({fig['cpu_ms_per_action'] / ref['cpu_ms_per_action']:.2f}x)", verdict]
    return "| " + " | ".join(cells) + " |"


def main() -> None:
    settings = sorted(p.name for p in (HERE / "seeds").iterdir() if p.is_dir())
    data = {s: load(s) for s in settings}
    summary, lines = {}, []
    for label, seeds in SEED_SETS.items():
        ref_rows = [data["reference"][s] for s in seeds]
        ref = pooled(ref_rows)
        lines += [f"\n{label}\n", "| setting | grasp success (95 % Wilson) | pushes that moved an object (95 % Wilson) | "
                  "paired difference, grasp success | CPU per action | within the reference's intervals |",
                  "|---|---|---|---|---|---|"]
        for name in ["reference"] + [s for s in settings if s != "reference"]:
            if not all(s in data[name] for s in seeds):
                lines.append(f"| {name} | stopped after {len(data[name])} seeds (below) | | | | |")
                continue
            rows = [data[name][s] for s in seeds]
            fig = pooled(rows)
            inside = (ref["grasp_ci95"][0] <= fig["grasp_success"] <= ref["grasp_ci95"][1],
                      ref["push_ci95"][0] <= fig["push_moved"] <= ref["push_ci95"][1])
            mean, half = paired(ref_rows, rows) if name != "reference" else (0.0, 0.0)
            summary.setdefault(name, {})[label] = dict(fig, grasp_inside=inside[0], push_inside=inside[1],
                                                       paired_points=[round(mean, 2), round(half, 2)],
                                                       cpu_ratio=fig["cpu_ms_per_action"] / ref["cpu_ms_per_action"])
            lines.append(table_row(name, fig, ref, inside, mean, half))
    for name in settings:  # a setting stopped early: against the reference on the seeds it has
        if name != "reference" and not all(s in data[name] for s in next(iter(SEED_SETS.values()))):
            seeds = sorted(data[name])
            ref, fig = pooled([data["reference"][s] for s in seeds]), pooled([data[name][s] for s in seeds])
            lower = sum(data[name][s]["grasp_successes"] < data["reference"][s]["grasp_successes"] for s in seeds)
            summary[name] = {"stopped_after_seeds": seeds, "reference_same_seeds": ref, "figures": fig}
            lines.append(f"\n{name}, stopped after seeds {seeds[0]}-{seeds[-1]}: grasp success {100 * fig['grasp_success']:.1f} % "
                         f"of {fig['grasps']} against the reference's {100 * ref['grasp_success']:.1f} % on the same seeds "
                         f"(lower on {lower} of {len(seeds)} seeds), pushes that moved an object {fig['pushes_moved']} / "
                         f"{fig['pushes']} against {ref['pushes_moved']} / {ref['pushes']}")
    for name, by_set in summary.items():
        if "stopped_after_seeds" in by_set:
            by_set["passes"] = False
            continue
        by_set["passes"] = name != "reference" and len(by_set) == len(SEED_SETS) and all(
            v["grasp_inside"] and v["push_inside"] for v in by_set.values())
    atomic_write_json(HERE / "summary.json", summary)
    print("\n".join(lines))
    print("\npasses:", {name: v["passes"] for name, v in summary.items() if name != "reference"})


if __name__ == "__main__":
    main()
