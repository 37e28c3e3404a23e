"""protocol.md's rule on the paired tables (grasp_sim_node.paired_study.summarize): the validity check, each
candidate's paired differences with their 95 % intervals, the scenes they leave and their CPU against `null`'s.
Writes summary.json and prints the table.

Run from the repository root: `python results/physics-primitives/paired/analyse.py`.
"""

from __future__ import annotations

from pathlib import Path

from cell_contract.files import atomic_write_json
from grasp_sim_node.paired_study import print_summary, read_pairs, summarize

HERE = Path(__file__).resolve().parent
SEEDS = (10, 11, 12)
NAMES = ("null", "empty_lift", "no_retreat")
CANDIDATES = NAMES[1:]
MARGIN = 0.02  # protocol.md: the paired difference's interval inside +-2 points


def main(here: Path = HERE, seeds=SEEDS, names=NAMES, margin=MARGIN) -> dict:
    runs = {f"seed{seed}": read_pairs(here / f"pairs-seed{seed}.csv", names) for seed in seeds
            if (here / f"pairs-seed{seed}.csv").exists()}
    summary = summarize(runs, names[1:], margin)
    atomic_write_json(here / "summary.json", summary)
    print_summary(summary, names[1:])
    return summary


if __name__ == "__main__":
    main()
