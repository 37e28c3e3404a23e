"""protocol.md's rule on the paired files: the validity check, each candidate's paired differences with their 95 %
intervals, the scenes they leave and their CPU against `null`'s. Writes summary.json and prints the tables.

Run from the repository root: `python results/physics-primitives/paired/analyse.py`.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from cell_contract.files import atomic_write_json

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from measure import SEEDS, read_pairs  # noqa: E402  (this folder's own script)
CANDIDATES = ("empty_lift", "no_retreat")
MARGIN = 0.02  # protocol.md: the paired difference's interval inside +-2 points
SCENE_SHIFT_M = 0.01


def paired_difference(pairs: list[tuple[bool, bool]]) -> dict:
    """(candidate, null) successes of the same commands: D = (b - c) / n and its 95 % interval (protocol.md)."""
    n = len(pairs)
    b = sum(1 for cand, ref in pairs if cand and not ref)
    c = sum(1 for cand, ref in pairs if ref and not cand)
    if n == 0:
        return dict(n=0, b=0, c=0, difference=None, interval=None)
    d = (b - c) / n
    half = 1.96 * math.sqrt(max(0.0, (b + c) / n ** 2 - (b - c) ** 2 / n ** 3))
    return dict(n=n, b=b, c=c, null_share=round(sum(ref for _, ref in pairs) / n, 4),
                candidate_share=round(sum(cand for cand, _ in pairs) / n, 4),
                difference=round(d, 4), interval=[round(d - half, 4), round(d + half, 4)])


def analyse() -> dict:
    runs = [dict(run=f"seed{seed}", rows=read_pairs(HERE / f"pairs-seed{seed}.csv")) for seed in SEEDS
            if (HERE / f"pairs-seed{seed}.csv").exists()]
    rows = [row for run in runs for row in run["rows"]]
    summary = dict(runs=[r["run"] for r in runs], commands=len(rows),
                   null_exact=all(r["null_exact"] for r in rows),
                   null_differs_at=[(run["run"], r["k"]) for run in runs for r in run["rows"] if not r["null_exact"]])
    for name in CANDIDATES:
        figures = {}
        for primitive, label in (("grasp", "grasp_success"), ("push", "pushes_moved")):
            pairs = [(r[name]["success"], r["null"]["success"]) for r in rows
                     if r["primitive"] == primitive and r["null"]["executed"] and r[name]["executed"]]
            figures[label] = paired_difference(pairs)
        inside = all(f["interval"] is not None and -MARGIN <= f["interval"][0] and f["interval"][1] <= MARGIN
                     for f in figures.values())
        scene_differs = sum(r[name]["shift_vs_null_m"] > SCENE_SHIFT_M for r in rows)
        cpu = {run["run"]: round(sum(r[name]["cpu_s"] for r in run["rows"])
                                 / sum(r["null"]["cpu_s"] for r in run["rows"]), 3) for run in runs}
        pooled_cpu = sum(r[name]["cpu_s"] for r in rows) / sum(r["null"]["cpu_s"] for r in rows)
        summary[name] = dict(
            **figures,
            passes_paired_rule=bool(inside and summary["null_exact"]),
            scene_differs_share=round(scene_differs / max(1, len(rows)), 4),
            cpu_ratio_to_null=round(pooled_cpu, 3), cpu_ratio_by_run=cpu,
            cpu_ms_per_action=round(1e3 * sum(r[name]["cpu_s"] for r in rows) / max(1, len(rows)), 1))
    summary["null_cpu_ms_per_action"] = round(1e3 * sum(r["null"]["cpu_s"] for r in rows) / max(1, len(rows)), 1)
    return summary


def main() -> None:
    summary = analyse()
    atomic_write_json(HERE / "summary.json", summary)
    print(f"{summary['commands']} commands over {', '.join(summary['runs'])}; null equals the driving cell exactly: "
          f"{summary['null_exact']}")
    print(f"null: {summary['null_cpu_ms_per_action']} ms CPU per action")
    for name in CANDIDATES:
        s = summary[name]
        for label in ("grasp_success", "pushes_moved"):
            f = s[label]
            print(f"{name:11s} {label:14s} n={f['n']:4d} null {f['null_share']:.3f} candidate {f['candidate_share']:.3f}"
                  f"  b={f['b']} c={f['c']}  D={f['difference']:+.4f} {f['interval']}")
        print(f"{name:11s} passes: {s['passes_paired_rule']}; scene differs after {s['scene_differs_share']:.1%} of "
              f"commands; CPU {s['cpu_ratio_to_null']}x null ({s['cpu_ratio_by_run']})")


if __name__ == "__main__":
    main()
