"""`grasp_cell bench`: performance figures as JSON, each with its reference from the same run."""

from __future__ import annotations

import importlib
import json
import os
import platform
import sys
import time
from collections.abc import Callable

# (section, module with bench_figures()); node packages are imported only here, at the top layer.
SECTIONS = (
    ("sim", "grasp_sim_node.sim_bench"),
    ("heightmap", "heightmap_node.heightmap_bench"),
    ("policy", "policy_node.policy_bench"),
    ("transport", "grasp_cell.bench.transport"),
    ("service", "grasp_cell.bench.service"),  # the policy's service call against its decision, over DDS
    ("cell", "grasp_cell.bench.cell_speed"),  # last: the whole cell, after its parts, in the same run
)
SECTION_NAMES = tuple(name for name, _ in SECTIONS)
CELL_RATIO_TARGET = 0.7  # the cell's attempts/s over sim_only_grasp_attempts_per_s


def _value(report: dict, section: str, figure: str) -> float | None:
    item = report.get(section, {}).get(figure)
    value = item.get("value") if isinstance(item, dict) else item
    return float(value) if isinstance(value, (int, float)) else None


def limits(report: dict) -> dict:
    """The physical limit beside the figures: the CPU work of one attempt (the parts measured in this run)
    spread perfectly over the cores, the serial chain one attempt cannot escape, and the cell against both."""
    cores = report["machine"]["cpus"] or 1
    parts = {
        "physics_ms": _value(report, "sim", "sim_physics_ms_per_grasp"),
        "render_ms": _value(report, "sim", "sim_render_ms_640x480"),
        "heightmap_ms": _value(report, "heightmap", "heightmap_fast_ms_median"),
        # as the cell decides (its thread count chosen by timing), else on the section's fixed threads
        "decision_ms": _value(report, "policy", "decision_ms_automatic_threads") or _value(report, "policy", "decision_ms"),
        "update_ms": _value(report, "policy", "update_ms_cell_threads") or _value(report, "policy", "update_ms"),
    }
    out: dict = {"parts_ms_per_attempt": parts, "cores": cores}
    if all(v is not None for v in parts.values()):
        total = sum(parts.values())
        serial = total - parts["update_ms"]  # the update overlaps the next primitive; the rest is one chain
        transport = _value(report, "transport", "image_one_way_ms_640x480_rgb8") or 0.0
        out.update({
            "parts_ms_total": round(total, 1),
            "limit_attempts_per_s": round(1e3 * cores / total, 2),
            "limit_note": "every part of an attempt perfectly spread over the cores",
            "critical_path_attempts_per_s": round(1e3 / (serial + 2 * transport), 2),
            "critical_path_note": "physics, render, heightmap and decision in series plus two image hops "
                                  "(frame, heightmap); the update overlaps the next primitive",
            "share_of_parts": {name: round(v / total, 3) for name, v in parts.items()},
        })
    sim_only = _value(report, "sim", "sim_only_grasp_attempts_per_s")
    cell = _value(report, "cell", "cell_grasp_attempts_per_s")
    if sim_only:
        out["sim_only_grasp_attempts_per_s"] = sim_only
    if cell is not None and sim_only:
        out["cell_ratio_to_sim_only"] = {"value": round(cell / sim_only, 3), "reference": CELL_RATIO_TARGET,
                                         "comparison": ">=", "ok": cell / sim_only >= CELL_RATIO_TARGET,
                                         "reference_note": "target: the whole cell with training keeps at least "
                                                           f"{CELL_RATIO_TARGET:.0%} of the sim's own attempt rate"}
    actions = (report.get("cell", {}).get("cell_grasp_attempts_per_s") or {}).get("actions_per_s")
    if isinstance(actions, (int, float)) and sim_only:
        # one scripted grasp with its s' render is one primitive, as one action of the cell is (a push too)
        out["cell_actions_ratio_to_sim_only"] = {
            "value": round(actions / sim_only, 3), "reference": CELL_RATIO_TARGET, "comparison": ">=",
            "ok": actions / sim_only >= CELL_RATIO_TARGET,
            "reference_note": f"target: the cell's actions/s at least {CELL_RATIO_TARGET:.0%} of the sim's own "
                              "primitives/s (a scripted grasp with its s' render)"}
    replayed = (report.get("cell", {}).get("sim_alone_on_the_cells_actions") or {}).get("actions_per_s")
    if isinstance(actions, (int, float)) and isinstance(replayed, (int, float)) and replayed:
        out["cell_actions_ratio_to_sim_on_its_actions"] = {
            "value": round(actions / replayed, 3), "reference": CELL_RATIO_TARGET, "comparison": ">=",
            "ok": actions / replayed >= CELL_RATIO_TARGET, "sim_actions_per_s": replayed,
            "reference_note": "the cell's actions/s against the sim alone executing the same commands (the cell "
                              "section's sim_alone_on_the_cells_actions): the same target, on the same work"}
    if cell is not None and "limit_attempts_per_s" in out:
        out["cell_ratio_to_limit"] = round(cell / out["limit_attempts_per_s"], 3)
        out["cell_ratio_to_critical_path"] = round(cell / out["critical_path_attempts_per_s"], 3)
        actions = report["cell"]["cell_grasp_attempts_per_s"].get("actions_per_s")
        if isinstance(actions, (int, float)):
            out["cell_actions_ratio_to_critical_path"] = round(actions / out["critical_path_attempts_per_s"], 3)
            out["cell_actions_note"] = ("the cell's actions/s over the chain: a push is an action like a grasp (decision, "
                                        "primitive, s') but no grasp attempt, so this is the share the cell reaches "
                                        "apart from the pushes it chose")
    return out


# the vector and matrix extensions that move these figures most (the same fp32 code runs 1.5-2x apart between two
# 2-core EPYCs with and without AVX-512)
CPU_FEATURES = ("avx2", "avx512f", "avx512_vnni", "avx512_bf16", "amx_tile")


def cpu_description(cpuinfo: str = "/proc/cpuinfo") -> dict:
    """The CPU's model name and which of CPU_FEATURES it has (empty where /proc/cpuinfo cannot be read)."""
    try:
        text = open(cpuinfo).read()
    except OSError:
        return {}
    first_cpu = text.split("\n\n", 1)[0]  # every CPU's block is alike: the first one's fields
    fields = dict(line.split(":", 1) for line in first_cpu.splitlines() if ":" in line)
    fields = {key.strip(): value.strip() for key, value in fields.items()}
    flags = set(fields.get("flags", "").split())
    return {"cpu": fields.get("model name", ""), "cpu_features": [f for f in CPU_FEATURES if f in flags]}


def report_header() -> dict:
    return {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
                    **cpu_description()},
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "load_average_at_start": [round(v, 2) for v in os.getloadavg()],
    }


def run_bench(only: list[str] | None = None, cell_attempts: int = 100) -> dict:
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
            report[section] = module.bench_figures(attempts=cell_attempts) if section == "cell" else module.bench_figures()
        except Exception as error:  # one failing section must not hide the others
            report[section] = {"error": repr(error)}
        report[section]["bench_wall_s"] = round(time.perf_counter() - start, 1)
    report["limits"] = limits(report)
    report["load_average_at_end"] = [round(v, 2) for v in os.getloadavg()]  # other work on the machine shows here
    return report


def _section_alone(name: str, figures: Callable[[], dict]) -> dict:
    """A report of one section run alone (a long one, never part of the default bench): its figures, its wall
    time and the load average at its end (other work on the machine shows there)."""
    report = report_header()
    start = time.perf_counter()
    report[name] = figures()
    report[name]["bench_wall_s"] = round(time.perf_counter() - start, 1)
    report["load_average_at_end"] = [round(v, 2) for v in os.getloadavg()]
    return report


def run_soak(attempts: int, replay_capacity: int) -> dict:
    """Only the soak section (grasp_cell/bench/soak.py): minutes to hours."""
    from .soak import bench_figures

    return _section_alone("soak", lambda: bench_figures(attempts=attempts, replay_capacity=replay_capacity))


def run_fuzz(messages: int, only: list[str] | None = None) -> dict:
    """Only the fuzz section (grasp_cell/bench/fuzz.py): minutes per node at 10 000 messages (the CI's fuzz tests
    send 1000)."""
    from .fuzz import bench_figures

    return _section_alone("fuzz", lambda: bench_figures(messages=messages, only=only))


def run_fleet_bench(cells, attempts: int, ratio: float) -> dict:
    """Only the fleet section (grasp_cell/bench/fleet_bench.py): several whole cells."""
    from .fleet_bench import bench_figures

    return _section_alone("fleet", lambda: bench_figures(cells=cells, attempts=attempts, ratio=ratio))


def run_fleet_soak(attempts: int, kill_every: int, replay_capacity: int, params_file: str | None = None) -> dict:
    from .fleet_bench import soak_figures

    return _section_alone("fleet_soak", lambda: soak_figures(attempts_total=attempts, kill_every=kill_every,
                                                             replay_capacity=replay_capacity, params_file=params_file))


def run_partition(cut_s: float, attempts: int) -> dict:
    """Only the partition (grasp_cell/bench/partition.py): a learner and a cell on two network namespaces whose
    link is cut for `cut_s` s; needs root, takes minutes."""
    from .partition import bench_figures

    return _section_alone("partition", lambda: bench_figures(cut_s=cut_s, attempts=attempts))


def run_viewer_cost(attempts: int, pairs: int) -> dict:
    """Only the viewer's cost (grasp_cell/bench/viewer_cost.py): 2 x pairs whole cells, so not in the default bench."""
    from .viewer_cost import bench_figures

    return _section_alone("viewer_cost", lambda: bench_figures(attempts=attempts, pairs=pairs))


def add_arguments(parser) -> None:
    parser.add_argument("--only", nargs="*", choices=SECTION_NAMES, help="sections to run (default: every section)")
    parser.add_argument("--cell-attempts", type=int, default=100,
                        help="grasp attempts of the whole-cell section (default 100; the first 10 actions are not timed)")
    parser.add_argument("--soak", action="store_true", help="only the soak: the whole cell for --soak-attempts grasp "
                       "attempts, node RSS / file descriptors sampled from /proc, leaked processes checked")
    parser.add_argument("--soak-attempts", type=int, default=5000, help="soak length in grasp attempts (default 5000)")
    parser.add_argument("--soak-replay-capacity", type=int, default=1000,
                       help="the policy's replay_capacity during the soak (default 1000: fills early)")
    parser.add_argument("--fuzz", type=int, nargs="?", const=10_000, default=None, metavar="N",
                        help="only the fuzz: N malformed messages (default 10000) per subscription of every node, "
                        "each node's RSS and open descriptors before and after, crashes")
    parser.add_argument("--fuzz-nodes", nargs="*", help="the fuzz's nodes (default all: grasp_sim_node "
                        "heightmap_node scripted_policy_heuristic scripted_policy_colour policy_node)")
    parser.add_argument("--fleet", action="store_true", help="only the fleet: batched against single decisions, "
                       "learner updates/s, N cells + 1 learner for each N of --fleet-cells (docs/fleet.md)")
    parser.add_argument("--fleet-cells", type=int, nargs="+", default=[1, 2], help="fleet sizes (default 1 2)")
    parser.add_argument("--fleet-attempts", type=int, default=20, help="grasp attempts per cell per fleet (default 20)")
    parser.add_argument("--fleet-ratio", type=float, default=1.0, help="the learner's updates_per_attempt (default 1.0)")
    parser.add_argument("--fleet-soak", action="store_true", help="only the fleet soak: 2 cells, one killed and "
                       "restarted every --fleet-soak-kill-every attempts, learner RSS / descriptors, leaked processes")
    parser.add_argument("--fleet-soak-attempts", type=int, default=10_000, help="fleet attempts in total (default 10000)")
    parser.add_argument("--fleet-soak-kill-every", type=int, default=1000, help="default 1000")
    parser.add_argument("--fleet-soak-params", help="ROS parameter YAML for the soak's nodes, as `grasp_cell run --params` "
                        "(e.g. smaller camera images and grid: the same code paths in less machine time)")
    parser.add_argument("--partition", action="store_true", help="only the partition: a learner and a cell in two "
                        "network namespaces, their link down for --partition-s, then up (needs root; docs/reliability.md)")
    parser.add_argument("--partition-s", type=float, default=120.0, help="how long the link is down (default 120 s)")
    parser.add_argument("--partition-attempts", type=int, default=10, help="grasp attempts of the cell (default 10)")
    parser.add_argument("--viewer-cost", action="store_true", help="only the viewer's cost: the same short training run "
                        "without and with `grasp_cell view` beside it, alternated; attempts/s and actions/s of each and "
                        "their ratio (needs the view extra; msgs_doc/viewer.md)")
    parser.add_argument("--viewer-cost-attempts", type=int, default=20, help="grasp attempts per run (default 20; the "
                        "first 5 actions are not timed)")
    parser.add_argument("--viewer-cost-pairs", type=int, default=2, help="pairs of runs, plain and viewed (default 2)")


def _print(report: dict) -> None:
    json.dump(report, sys.stdout, indent=2)
    sys.stdout.write("\n")


def main(args) -> int:
    if getattr(args, "fuzz", None) is not None:
        report = run_fuzz(args.fuzz, args.fuzz_nodes)
        _print(report)
        return 1 if report["fuzz"]["crashes"] or any("error" in r for r in report["fuzz"]["nodes"].values()) else 0
    if getattr(args, "partition", False):
        report = run_partition(args.partition_s, args.partition_attempts)
        _print(report)
        section = report["partition"]
        return 1 if section.get("error") or section.get("exit_codes", [0]) != [0, 0] else 0
    if getattr(args, "fleet", False) or getattr(args, "fleet_soak", False):
        report = (run_fleet_soak(args.fleet_soak_attempts, args.fleet_soak_kill_every, args.soak_replay_capacity,
                                 args.fleet_soak_params)
                  if args.fleet_soak else run_fleet_bench(args.fleet_cells, args.fleet_attempts, args.fleet_ratio))
        _print(report)
        section = report.get("fleet_soak") or {}
        return 1 if section.get("error") or section.get("leaked_processes") else 0
    if getattr(args, "viewer_cost", False):
        report = run_viewer_cost(args.viewer_cost_attempts, args.viewer_cost_pairs)
        _print(report)
        return 1 if report["viewer_cost"]["errors"] else 0
    if getattr(args, "soak", False):
        report = run_soak(args.soak_attempts, args.soak_replay_capacity)
        _print(report)
        return 1 if report["soak"]["error"] or report["soak"]["leaked_processes"] else 0
    report = run_bench(args.only, args.cell_attempts)
    _print(report)
    return 0
