"""The paired measurement of protocol.md (grasp_sim_node.paired_study): every command of a learning run executed
from the same world state by today's physics and by each candidate, in forked children. One table per run
(`pairs-seedS.csv`, a row per command); a table already written is kept, so a study resumes run by run.

Run from the repository root: `python results/physics-primitives/paired/measure.py [RUNS_DIR]`, where RUNS_DIR holds
seed10/, seed11/ and seed12/ with their outcomes.csv (default: learning-runs/ here, the runs protocol.md names).
"""

from __future__ import annotations

import sys
from pathlib import Path

from cell_contract.run_tables import OUTCOMES_CSV, commands, read_table
from grasp_sim_node.paired_study import paired_run, write_pairs

HERE = Path(__file__).resolve().parent
SEEDS = (10, 11, 12)
BASE = {"empty_close_skips_lift": False}  # the defaults when this ran: the measurement then adopted empty_lift
SETTINGS = {
    "null": {},  # today's physics, in a child like the others: the validity check and the CPU reference
    "empty_lift": {"empty_close_skips_lift": True},
    "no_retreat": {"push_retreat": False},
}


def main(runs_dir: Path, here: Path = HERE, seeds=SEEDS, settings=SETTINGS, base=BASE) -> None:
    for seed in seeds:
        path = here / f"pairs-seed{seed}.csv"
        if path.exists():
            continue
        run_commands = commands([r for r in read_table(runs_dir / f"seed{seed}" / OUTCOMES_CSV)
                                 if r["executed"] == "1"])
        write_pairs(path, paired_run(seed, run_commands, settings, base, log=lambda line: print(line, flush=True)),
                    settings)
        print(f"seed {seed}: {len(run_commands)} commands written", flush=True)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if sys.argv[1:] else HERE / "learning-runs")
