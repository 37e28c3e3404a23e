"""Per-seed outcome files of every setting of protocol.md; a file already written is kept (the run resumes).

Run from the repository root: `python results/physics-steps/measure.py [SETTING ...]`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from cell_contract.files import atomic_write_json
from grasp_sim_node.outcome_study import run_setting

REFERENCE = {"sleeping": False, "close_until_still": False, "ik_iterations": 50}  # the physics before these settings
SETTINGS = {
    "reference": REFERENCE,
    "sleeping": dict(REFERENCE, sleeping=True),
    "close": dict(REFERENCE, close_until_still=True),
    "ik20": dict(REFERENCE, ik_iterations=20),
    "all": {"sleeping": True, "close_until_still": True, "ik_iterations": 20},
    # the two candidates left once `all` failed, together, as protocol.md's adoption rule asks
    "sleeping_close": dict(REFERENCE, sleeping=True, close_until_still=True),
}
SEEDS = list(range(100, 124))
ACTIONS = 30
HERE = Path(__file__).resolve().parent


def main(names: list[str]) -> None:
    """SETTING ... [seeds=A-B]: the settings named (all by default), on seeds A..B of SEEDS (all by default)."""
    seeds = SEEDS
    for item in [n for n in names if n.startswith("seeds=")]:
        first, last = (int(v) for v in item[6:].split("-"))
        seeds = [s for s in SEEDS if first <= s <= last]
        names.remove(item)
    for name in names or list(SETTINGS):
        for seed in seeds:
            path = HERE / "seeds" / name / f"seed-{seed}.json"
            if path.exists():
                continue
            result = run_setting(SETTINGS[name], [seed], ACTIONS)
            atomic_write_json(path, dict(setting=name, actions=ACTIONS, **result["per_seed"][0],
                                         changes=SETTINGS[name]))
            print(name, seed, result["per_seed"][0], flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
