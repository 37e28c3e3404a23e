"""`grasp_cell run`: the whole cell in one command, with a progress bar.

Starts grasp_sim_node, heightmap_node and policy_node as processes on a private DDS
domain, runs N grasp attempts, stops everything cleanly and leaves in runs/<name>/:
attempts.csv, metrics.csv, learning_curve.png, summary.json, checkpoints/ and logs/.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

from tqdm import tqdm

from cell_contract.dds import cell_environment, private_domain_id

from .launcher import CellProcesses
from .monitor import OutcomeMonitor
from .plots import plot_learning_curve, read_grasp_successes

class BackgroundRecorder:
    """A BagRecorder spinning on its own thread while the run goes on."""

    def __init__(self, output: Path, domain: int):
        from .record import BagRecorder

        self.recorder = BagRecorder(output, "mcap", domain_id=domain)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name="recorder", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.recorder.spin_for(0.2)

    def stop(self) -> dict[str, int]:
        self._stop.set()
        self._thread.join()
        return self.recorder.close()


STALL_TIMEOUT_S = 180.0  # no outcome for this long = the cell is stuck; stop and say so


def node_parameters(args, run_dir: Path) -> dict[str, dict]:
    return {
        "grasp_sim_node": {"seed": args.seed, "object_set": args.object_set, "camera_rate": 0.0},
        "heightmap_node": {},
        "policy_node": {"seed": args.seed, "replay": args.replay, "run_dir": str(run_dir),
                        "resume": str(bool(args.resume)).lower()},
    }


def run_cell(args) -> dict:
    name = args.name or f"{args.replay}-seed{args.seed}-{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir = Path(args.out) / name
    if run_dir.exists() and not args.resume and any(run_dir.iterdir()):
        raise SystemExit(f"{run_dir} exists; pass --resume to continue it or --name for a new run")
    run_dir.mkdir(parents=True, exist_ok=True)
    domain = args.domain_id if args.domain_id is not None else private_domain_id()
    os.environ.update({k: v for k, v in cell_environment(domain).items() if k.startswith(("ROS_", "RMW_", "FASTRTPS"))})

    cell = CellProcesses(domain, run_dir / "logs", node_parameters(args, run_dir), args.params)
    monitor = OutcomeMonitor(domain)
    recording = BackgroundRecorder(run_dir / "bag", domain) if getattr(args, "record", False) else None
    start = time.monotonic()
    last_progress = start
    error = None
    cell.start()
    try:
        with tqdm(total=args.attempts, unit="grasp", desc=name, dynamic_ncols=True) as bar:
            while monitor.grasps < args.attempts:
                monitor.spin_for(0.2)
                if monitor.grasps > bar.n:
                    bar.update(monitor.grasps - bar.n)
                    last_progress = time.monotonic()
                    elapsed = time.monotonic() - start
                    bar.set_postfix(success50=f"{monitor.recent_success:.2f}", pushes=monitor.pushes,
                                    att_s=f"{monitor.grasps / elapsed:.2f}")
                dead = cell.dead()
                if dead:
                    error = f"{dead[0]} exited:\n{cell.log_tail(dead[0])}"
                    break
                if time.monotonic() - last_progress > STALL_TIMEOUT_S:
                    error = f"no grasp outcome for {STALL_TIMEOUT_S:.0f} s; see {run_dir / 'logs'}"
                    break
    except KeyboardInterrupt:
        error = "interrupted"
    finally:
        wall = time.monotonic() - start
        monitor.close()
        exit_codes = cell.stop()
        bag_counts = recording.stop() if recording else None

    summary = {
        "run_dir": str(run_dir), "attempts": monitor.grasps, "successes": monitor.successes,
        "success_rate": round(monitor.successes / monitor.grasps, 4) if monitor.grasps else None,
        "pushes": monitor.pushes, "rejected": monitor.rejected, "wall_s": round(wall, 1),
        "attempts_per_s": round(monitor.grasps / wall, 3) if wall > 0 else None,
        "replay": args.replay, "seed": args.seed, "object_set": args.object_set,
        "domain_id": domain, "exit_codes": exit_codes, "error": error,
        "bag": {"path": str(run_dir / "bag"), "messages": bag_counts} if recording else None,
    }
    attempts_csv = run_dir / "attempts.csv"
    if attempts_csv.exists():
        successes = read_grasp_successes(attempts_csv)
        if successes:
            plot_learning_curve(successes, run_dir / "learning_curve.png", title=f"grasp success: {name}")
    temporary = run_dir / "summary.json.tmp"
    temporary.write_text(json.dumps(summary, indent=2))
    temporary.replace(run_dir / "summary.json")
    return summary


def main(args) -> int:
    summary = run_cell(args)
    print(json.dumps({k: summary[k] for k in ("run_dir", "attempts", "success_rate", "pushes", "wall_s",
                                              "attempts_per_s", "error")}, indent=2))
    return 1 if summary["error"] else 0
