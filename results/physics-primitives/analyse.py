"""protocol.md's acceptance rule: the scripted study by ../physics-steps/analyse.py, then the replayed learning
cells' commands by the same checks; prints the README's tables and writes summary.json here.

Run from the repository root: `python results/physics-primitives/analyse.py`.
"""

from __future__ import annotations

import importlib.util
import json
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
        lo, hi = fig["grasp_ci95"]
        plo, phi = fig["push_ci95"]
        verdict = "" if name == "reference" else ("**yes**" if all(inside) else
                                                  f"no ({'grasps' if not inside[0] else ''}{' pushes' if not inside[1] else ''})")
        lines.append(f"| {name} | {100 * fig['grasp_success']:.1f} % of {fig['grasps']} ({100 * lo:.1f}-{100 * hi:.1f}) | "
                     f"{fig['pushes_moved']} / {fig['pushes']} = {100 * fig['push_moved']:.1f} % ({100 * plo:.1f}-{100 * phi:.1f}) | "
                     f"{'' if name == 'reference' else f'{mean:+.1f} ± {half:.1f} points'} | {removed} | "
                     f"{fig['cpu_ms_per_action']:.1f} ms ({entry['cpu_ratio']:.2f}x) | {verdict} |")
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


if __name__ == "__main__":
    main()
