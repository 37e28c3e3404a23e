"""Per-seed outcome files of every setting of protocol.md, by ../physics-steps/measure.py's procedure (a file
already written is kept, so a run resumes).

Run from the repository root: `python results/physics-ik/measure.py [SETTING ...] [seeds=A-B]`.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BEFORE = {"sleep_each_at_rest": False, "ik_stride": 1, "lift_ik_stride": 1}  # the physics before (the defaults then)
SETTINGS = {
    "reference": BEFORE,
    "sleep_each": dict(BEFORE, sleep_each_at_rest=True),
    "ik_stride2": dict(BEFORE, ik_stride=2),
    "both": dict(BEFORE, sleep_each_at_rest=True, ik_stride=2),
    "ik_stride3_sleep": dict(BEFORE, sleep_each_at_rest=True, ik_stride=3),  # measured once `both` passed
    "lift_stride3": dict(BEFORE, sleep_each_at_rest=True, lift_ik_stride=3),  # protocol.md's addendum
}


def steps_script(name: str):
    """A script of ../physics-steps/ as a module."""
    spec = importlib.util.spec_from_file_location(f"physics_steps_{name}", HERE.parent / "physics-steps" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


if __name__ == "__main__":
    measure = steps_script("measure")
    measure.SETTINGS, measure.HERE = SETTINGS, HERE
    measure.main(sys.argv[1:] or ["reference", "sleep_each", "ik_stride2", "both"])
