"""Test isolation and tiers.

Isolation: every pytest process gets its own DDS domain, localhost discovery only.

Tiers, one folder each, with a marker of the same name set from the folder:
- `test/unit/`: pure cores. No DDS graph, no node process (a short tool such as `git ls-files` is fine).
  A module there that imports one of `NODE_IMPORTS` fails collection, so the tier stays what it says.
- `test/nodes/`: one node (or one process) over DDS.
- `test/system/`: whole cells, fleets, studies, builds, network namespaces.
`slow` is every test outside `unit`, plus a pure test that is slow for another reason (a training run), which
carries `@pytest.mark.slow` itself. `make test-fast` runs `-m "not slow"`; `make test` runs everything.
Helpers shared by the tiers (`node_process`, `ros_probe`, `small_disk`, `fault_checks`) live in `test/` itself.

Order: the modules run longest first (`run_order`), so that on `make test`'s two workers (`--dist loadfile
--no-loadscope-reorder`: whole modules, in this order, to whichever worker is free) the many short unit modules
fill the end and no long module starts last. Without `--no-loadscope-reorder`, pytest-xdist would send the
modules with the most tests first, which puts the system tier's few long tests at the end.
"""

import ast
import functools
import os
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(TESTS))  # the tiers' shared helpers
TIERS = ("unit", "nodes", "system")
# a test may reuse another tier's builders (`from test_policy_agent import small_config`); module names are unique
sys.path[1:1] = [str(TESTS / tier) for tier in TIERS]

from cell_contract.dds import cell_environment, private_domain_id, remove_dead_shm_segments  # noqa: E402

os.environ.update(cell_environment(domain_id=private_domain_id()))

# Importing any of these (or a submodule) means the module joins a DDS graph or starts a node.
NODE_IMPORTS = frozenset({"multiprocessing", "rclpy", "node_process", "ros_probe", "grasp_cell.cell.launcher"})


def imported_modules(path: Path) -> set[str]:
    """Every absolute module name a Python file imports, with each of its parent packages."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            modules = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            modules = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        else:
            continue
        for module in modules:
            parts = module.split(".")
            names.update(".".join(parts[:i]) for i in range(1, len(parts) + 1))
    return names


def tier_of(path: Path) -> str:
    relative = path.resolve().relative_to(TESTS)
    if len(relative.parts) < 2 or relative.parts[0] not in TIERS:
        raise pytest.UsageError(f"{path}: a test module belongs in one of test/{{{','.join(TIERS)}}}/")
    return relative.parts[0]


@functools.cache
def check_tier(path: Path) -> str:
    tier = tier_of(path)
    if tier == "unit" and (joined := sorted(imported_modules(path) & NODE_IMPORTS)):
        raise pytest.UsageError(f"{path}: imports {', '.join(joined)} and so belongs in test/nodes/ or "
                                "test/system/, not test/unit/")
    return tier


# The modules that take over a minute on a fresh clone (`make test --durations`), longest first: each starts
# before any other module, so neither worker is left with one of them after the other has run out of work.
LONGEST_MODULES = ("system/test_study_v2.py", "system/test_viewer.py", "system/test_tf2_msgs_build.py",
                   "system/test_reliability_crash.py", "system/test_fleet_partition.py",
                   "system/test_reliability_fuzz_policy.py", "system/test_fleet.py", "system/test_bench_fuzz.py")
# the tiers after those: whole cells, then single nodes, then the short unit modules as the filling at the end
TIER_ORDER = ("system", "nodes", "unit")


def run_order(path: Path) -> tuple[int, int]:
    relative = path.resolve().relative_to(TESTS).as_posix()
    if relative in LONGEST_MODULES:
        return (0, LONGEST_MODULES.index(relative))
    return (1, TIER_ORDER.index(tier_of(path)))


def pytest_collection_modifyitems(config, items):
    for item in items:
        tier = check_tier(Path(item.fspath))
        item.add_marker(getattr(pytest.mark, tier))
        if tier != "unit":
            item.add_marker(pytest.mark.slow)
    # stable: a module's tests keep their order, and modules of one rank keep their collection order
    items.sort(key=lambda item: run_order(Path(item.fspath)))


def pytest_sessionfinish(session, exitstatus):
    # the kill tests' nodes leave their shared-memory segments; the next cell start would remove them, this
    # removes them now (2 s: past any creation still in flight, see remove_dead_shm_segments)
    remove_dead_shm_segments(min_age_s=2.0)
