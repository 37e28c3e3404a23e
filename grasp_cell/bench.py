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
    ("transport", "grasp_cell.transport_bench"),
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
    """Only the soak section (grasp_cell/soak.py): minutes to hours, so never part of the default bench."""
    from .soak import bench_figures

    report = report_header()
    start = time.perf_counter()
    report["soak"] = bench_figures(attempts=attempts, replay_capacity=replay_capacity)
    report["soak"]["bench_wall_s"] = round(time.perf_counter() - start, 1)
    return report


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
