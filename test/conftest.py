"""Test isolation and tiers.

Isolation: every pytest process gets its own DDS domain, localhost discovery only.

Tiers: a test module that starts processes or joins a DDS graph is `slow`, found from its imports
(`SLOW_IMPORTS`), so a new test lands in the right tier without a marker. A pure test that is slow for
another reason (a training run) carries `@pytest.mark.slow` itself. `make test-fast` runs `-m "not slow"`;
`make test` runs everything.
"""

import ast
import functools
import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from cell_contract.dds import cell_environment, private_domain_id, remove_dead_shm_segments  # noqa: E402

os.environ.update(cell_environment(domain_id=private_domain_id()))

# Importing any of these (or a submodule) means the module starts processes or joins DDS.
SLOW_IMPORTS = frozenset({"subprocess", "multiprocessing", "rclpy", "node_process", "ros_probe",
                          "grasp_cell.cell.launcher", "grasp_cell.bench"})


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


@functools.cache
def starts_processes_or_dds(path: Path) -> bool:
    return bool(imported_modules(path) & SLOW_IMPORTS)


def pytest_collection_modifyitems(config, items):
    for item in items:
        if starts_processes_or_dds(Path(item.fspath)):
            item.add_marker(pytest.mark.slow)


def pytest_sessionfinish(session, exitstatus):
    # the kill tests' nodes leave their shared-memory segments; the next cell start would remove them, this
    # removes them now (2 s: past any creation still in flight, see remove_dead_shm_segments)
    remove_dead_shm_segments(min_age_s=2.0)
