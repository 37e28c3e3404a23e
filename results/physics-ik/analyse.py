"""protocol.md's acceptance rule applied to the per-seed files, by ../physics-steps/analyse.py; prints the
README's tables and writes summary.json here.

Run from the repository root: `python results/physics-ik/analyse.py`.
"""

from __future__ import annotations

from pathlib import Path

from measure import steps_script

if __name__ == "__main__":
    analyse = steps_script("analyse")
    analyse.HERE = Path(__file__).resolve().parent
    analyse.main()
