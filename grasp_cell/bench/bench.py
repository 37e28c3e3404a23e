"""`grasp_cell bench`: performance figures as JSON, each with its reference from the same run."""

from __future__ import annotations

import importlib
import json
import os
import platform
import sys
import time

# (section, module with bench_figures()); node packages are imported only here, at the top floor.
SECTIONS = (
    ("sim", "grasp_sim_node.bench"),
    ("heightmap", "heightmap_node.bench"),
    ("policy", "policy_node.bench"),
    ("transport", "grasp_cell.bench.transport"),
)


def report_header() -> dict:
    return {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def run_bench(only: list[str] | None = None) -> dict:
    report = report_header()
    for section, module_name in SECTIONS:
        if only and section not in only:
            continue
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as error:
            report[section] = {"skipped": f"{module_name} not available: {error}"}
            continue
        start = time.perf_counter()
        try:
            report[section] = module.bench_figures()
        except Exception as error:  # one failing section must not hide the others
            report[section] = {"error": repr(error)}
        report[section]["bench_wall_s"] = round(time.perf_counter() - start, 1)
    return report


def run_soak(attempts: int, replay_capacity: int) -> dict:
    """Only the soak section (grasp_cell/bench/soak.py): minutes to hours, so never part of the default bench."""
    from .soak import bench_figures

    report = report_header()
    start = time.perf_counter()
    report["soak"] = bench_figures(attempts=attempts, replay_capacity=replay_capacity)
    report["soak"]["bench_wall_s"] = round(time.perf_counter() - start, 1)
    return report


def add_arguments(parser) -> None:
    parser.add_argument("--only", nargs="*", choices=("sim", "heightmap", "policy", "transport"), help="sections to run")
    parser.add_argument("--soak", action="store_true", help="only the soak: the whole cell for --soak-attempts grasp "
                       "attempts, node RSS / file descriptors sampled from /proc, leaked processes checked")
    parser.add_argument("--soak-attempts", type=int, default=5000, help="soak length in grasp attempts (default 5000)")
    parser.add_argument("--soak-replay-capacity", type=int, default=1000,
                       help="the policy's replay_capacity during the soak (default 1000: fills early)")


def main(args) -> int:
    if getattr(args, "soak", False):
        report = run_soak(args.soak_attempts, args.soak_replay_capacity)
        json.dump(report, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 1 if report["soak"]["error"] or report["soak"]["leaked_processes"] else 0
    report = run_bench(args.only)
    json.dump(report, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0
