"""The targeted baselines' table: every finished run of README.md's protocol, per algorithm.

    .venv/bin/python results/targeted-v2/baselines/analyse.py

Reads <algo>-seed<k>/summary.json (a run is finished when its summary holds its test) and shipped-in-env/,
writes summary.json and summary.md here. Per run: the test's mean over the 5 test seeds with its t interval
over them. Per algorithm: the mean over its finished training seeds of those means, with a t interval over the
training seeds (none with fewer than 2), and the per-grasp figures the same way.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from cell_contract.files import atomic_write_json, atomic_write_text
from grasp_cell.targeted.scoring import t_interval

HERE = Path(__file__).resolve().parent
ALGOS = {"dqn": "SB3 DQN", "ddpg": "SB3 DDPG", "cell_dqn": "cell DQN on the env"}
METRICS = ("success_ratio", "target_hit_per_grasp", "wrong_lifts_per_grasp")
RUN = re.compile(r"^(dqn|ddpg|cell_dqn)-seed(\d+)$")


def finished_runs() -> dict[str, dict[int, dict]]:
    runs: dict[str, dict[int, dict]] = {}
    for directory in sorted(HERE.iterdir()):
        match = RUN.match(directory.name)
        summary_path = directory / "summary.json"
        if not match or not summary_path.is_file():
            continue
        algo, seed = match.group(1), int(match.group(2))
        summary = json.loads(summary_path.read_text()).get(algo, {})
        if summary.get("test"):
            runs.setdefault(algo, {})[seed] = summary
    return runs


def cell(value: dict) -> str:
    if value["mean"] is None:
        return "-"
    interval = f" [{value['ci95'][0]:.3f}, {value['ci95'][1]:.3f}]" if value["ci95"] else ""
    return f"{value['mean']:.3f}{interval}"


def main() -> int:
    runs = finished_runs()
    table = {}
    for algo, by_seed in runs.items():
        per_seed = {seed: {m: s["test"]["summary"][m] for m in METRICS} for seed, s in sorted(by_seed.items())}
        table[algo] = {
            "label": ALGOS[algo], "training_seeds": sorted(by_seed),
            "per_training_seed": {str(k): v for k, v in per_seed.items()},
            **{m: t_interval([v[m]["mean"] for v in per_seed.values()]) for m in METRICS},
            "wall_s": [s["wall_seconds"] for _, s in sorted(by_seed.items())],
        }
    shipped_path = HERE / "shipped-in-env" / "summary.json"
    shipped = json.loads(shipped_path.read_text())["cell_dqn"]["test"] if shipped_path.is_file() else None
    document = {"what": "targeted baselines in GraspCell-v0, random colours, a target per scene, tested frozen on 5 test "
                        "seeds x 50 episodes (README.md)",
                "algorithms": table,
                "shipped_network_in_env": {m: shipped["summary"][m] for m in METRICS} if shipped else None,
                "chance_random_object": shipped["chance_random_object"] if shipped else None}
    atomic_write_json(HERE / "summary.json", document)
    lines = ["| policy | training seeds | success ratio | target hits per grasp | wrong lifts per grasp |",
             "|---|---|---|---|---|"]
    for algo in ALGOS:
        if algo in table:
            row = table[algo]
            lines.append(f"| {row['label']} | {', '.join(map(str, row['training_seeds']))} | "
                         + " | ".join(cell(row[m]) for m in METRICS) + " |")
            for seed, values in row["per_training_seed"].items():
                lines.append(f"| {row['label']}, training seed {seed} (interval over test seeds) | {seed} | "
                             + " | ".join(cell(values[m]) for m in METRICS) + " |")
    if shipped:
        lines.append("| the shipped network, same test | 0 | " + " | ".join(cell(shipped["summary"][m]) for m in METRICS) + " |")
        lines.append(f"| chance: a random object of a fresh scene | | {shipped['chance_random_object']:.3f} | | |")
    atomic_write_text(HERE / "summary.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
