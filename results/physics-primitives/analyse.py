"""protocol.md's acceptance rule: the scripted study by ../physics-steps/analyse.py, then the replayed learning
cells' commands by the same checks; prints the README's tables and writes summary.json here.

Run from the repository root: `python results/physics-primitives/analyse.py`.
"""

from __future__ import annotations

import importlib.util
import json
import statistics
from pathlib import Path

from cell_contract.files import atomic_write_json

HERE = Path(__file__).resolve().parent
REPLAYS = "the three replayed learning runs"


def _steps_analyse():
    spec = importlib.util.spec_from_file_location("physics_steps_analyse", HERE.parent / "physics-steps" / "analyse.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.HERE = HERE
    module.T_95[2] = 4.303  # three replays
    return module


def main() -> None:
    steps = _steps_analyse()
    steps.main()  # the study's tables; writes summary.json
    summary = json.loads((HERE / "summary.json").read_text())
    settings = sorted(p.name for p in (HERE / "seeds").iterdir() if p.is_dir())
    replays = {s: sorted((json.loads(f.read_text()) for f in (HERE / "seeds" / s).glob("replay-*.json")),
                         key=lambda r: r["seed"]) for s in settings}
    reference = replays["reference"]
    ref = steps.pooled(reference)
    lines = [f"\n{REPLAYS} (the first 265 executed actions of each)\n",
             "| setting | grasp success (95 % Wilson) | pushes that moved an object (95 % Wilson) | paired difference, "
             "grasp success (per replay) | objects removed | CPU per action | within the reference's intervals |",
             "|---|---|---|---|---|---|---|"]
    for name in ["reference"] + [s for s in settings if s != "reference"]:
        rows = replays[name]
        if len(rows) != len(reference):
            lines.append(f"| {name} | {len(rows)} of {len(reference)} replays | | | | | |")
            continue
        fig = steps.pooled(rows)
        inside = (ref["grasp_ci95"][0] <= fig["grasp_success"] <= ref["grasp_ci95"][1],
                  ref["push_ci95"][0] <= fig["push_moved"] <= ref["push_ci95"][1])
        mean, half = steps.paired(reference, rows) if name != "reference" else (0.0, 0.0)
        removed = sum(r["objects_removed"] for r in rows)
        entry = dict(fig, objects_removed=removed, grasp_inside=inside[0], push_inside=inside[1],
                     paired_points=[round(mean, 2), round(half, 2)],
                     cpu_ratio=fig["cpu_ms_per_action"] / ref["cpu_ms_per_action"])
        summary.setdefault(name, {})[REPLAYS] = entry
        lines.append(steps.table_row(name, fig, ref, inside, mean, half, (str(removed),)))
    for name, by_set in summary.items():
        if name == "reference" or "stopped_after_seeds" in by_set:
            continue
        by_set["passes"] = REPLAYS in by_set and all(
            v["grasp_inside"] and v["push_inside"] for k, v in by_set.items() if isinstance(v, dict))
    spread = [reference] + [sorted((json.loads(f.read_text()) for f in d.glob("replay-*.json")), key=lambda r: r["seed"])
                            for d in sorted((HERE / "spread").iterdir())] if (HERE / "spread").is_dir() else []
    if spread:
        lines += ["\nthe reference against itself, every command moved 0-4 micrometres along x (`spread/`)\n",
                  "| offset | grasp success | pushes that moved an object | objects removed | CPU per action |", "|---|---|---|---|---|"]
        summary["reference_spread"] = []
        for rows in spread:
            fig = steps.pooled(rows)
            offset = rows[0].get("offset_um", 0)
            summary["reference_spread"].append(dict(fig, offset_um=offset))
            lines.append(f"| {offset} um | {100 * fig['grasp_success']:.1f} % of {fig['grasps']} | {fig['pushes_moved']} / "
                         f"{fig['pushes']} = {100 * fig['push_moved']:.1f} % | {sum(r['objects_removed'] for r in rows)} | "
                         f"{fig['cpu_ms_per_action']:.1f} ms |")
    atomic_write_json(HERE / "summary.json", summary)
    print("\n".join(lines))
    print("\npasses (study and replays):", {n: v.get("passes") for n, v in summary.items() if isinstance(v, dict) and n != "reference"})


T_4 = 2.776  # two-sided 95 % Student t, 4 degrees of freedom (five realizations)
FIRST_STUDY_SETS = ("all 24 seeds (100-123)", "seeds 100-107")


def _mean_interval(values: list[float]) -> tuple[float, float, float]:
    mean = statistics.mean(values)
    half = T_4 * statistics.stdev(values) / len(values) ** 0.5
    return mean, mean - half, mean + half


def second() -> None:
    """The addendum's measurement: fresh study seeds by the first rule, replays by their realizations' spread."""
    steps = _steps_analyse()
    steps.HERE = HERE / "second"
    steps.SEED_SETS = {"seeds 124-147": range(124, 148), "seeds 124-131": range(124, 132)}
    steps.main()
    summary = json.loads((HERE / "second" / "summary.json").read_text())
    first = json.loads((HERE / "summary.json").read_text())
    folder = HERE / "second" / "replays"
    settings = sorted(p.name for p in folder.iterdir() if p.is_dir())
    figures = {}
    for name in settings:
        rows = [json.loads(f.read_text()) for f in folder.joinpath(name).glob("replay-*.json")]
        by_offset = {}
        for r in rows:
            by_offset.setdefault(r["offset_um"], []).append(r)
        realizations = [steps.pooled(v) for _, v in sorted(by_offset.items()) if len(v) == 3]
        figures[name] = dict(
            realizations=len(realizations),
            grasp_success=[round(f["grasp_success"], 4) for f in realizations],
            push_moved=[round(f["push_moved"], 4) for f in realizations],
            cpu_ms_per_action_each=[round(f["cpu_ms_per_action"], 1) for f in realizations],
            cpu_ms_per_action=1e3 * sum(r["cpu_s"] for r in rows) / max(1, sum(r["actions"] for r in rows)))
    ref = figures["reference"]
    lines = ["\nthe replays of external-seed0-2 (first 265 executed actions), five realizations each (0-4 micrometres)\n",
             "| setting | grasp success, mean of 5 [reference's 95 % t] | pushes that moved an object, mean of 5 | "
             "CPU per action, 15 replays (each realization) | within |", "|---|---|---|---|---|"]
    intervals = {key: _mean_interval(ref[key]) for key in ("grasp_success", "push_moved")} if ref["realizations"] == 5 else {}
    for name in ["reference"] + [s for s in settings if s != "reference"]:
        fig = figures[name]
        if fig["realizations"] != 5 or not intervals:
            lines.append(f"| {name} | {fig['realizations']} of 5 realizations | | | |")
            continue
        means = {key: statistics.mean(fig[key]) for key in intervals}
        inside = {key: intervals[key][1] <= means[key] <= intervals[key][2] for key in intervals}
        fig.update(means=means, inside=inside, cpu_ratio=fig["cpu_ms_per_action"] / ref["cpu_ms_per_action"])
        g, p = intervals["grasp_success"], intervals["push_moved"]
        lines.append(
            f"| {name} | {100 * means['grasp_success']:.1f} %"
            f"{f' [{100 * g[1]:.1f}, {100 * g[2]:.1f}]' if name == 'reference' else ''} | "
            f"{100 * means['push_moved']:.1f} %{f' [{100 * p[1]:.1f}, {100 * p[2]:.1f}]' if name == 'reference' else ''} | "
            f"{fig['cpu_ms_per_action']:.1f} ms ({fig['cpu_ratio']:.2f}x; {', '.join(map(str, fig['cpu_ms_per_action_each']))}) | "
            f"{'' if name == 'reference' else ('**yes**' if all(inside.values()) else 'no')} |")
    verdicts = {}
    for name in ("empty_lift", "no_retreat"):
        study_now = all(summary[name][k]["grasp_inside"] and summary[name][k]["push_inside"] for k in steps.SEED_SETS)
        study_first = all(first[name][k]["grasp_inside"] and first[name][k]["push_inside"] for k in FIRST_STUDY_SETS)
        replays_ok = bool(figures[name].get("inside")) and all(figures[name]["inside"].values())
        verdicts[name] = dict(study=study_now, first_study=study_first, replays=replays_ok,
                              passes=study_now and study_first and replays_ok)
    passing = [n for n, v in verdicts.items() if v["passes"]]
    adopted = min(passing, key=lambda n: figures[n]["cpu_ms_per_action"]) if passing else None
    summary["replays"], summary["verdicts"], summary["adopted"] = figures, verdicts, adopted
    atomic_write_json(HERE / "second" / "summary.json", summary)
    print("\n".join(lines))
    print("\nverdicts (the sim tests are run apart):", verdicts, "\nadopted:", adopted)


if __name__ == "__main__":
    main()
    if (HERE / "second" / "replays").is_dir():
        second()
