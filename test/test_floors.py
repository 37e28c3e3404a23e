"""The floor order of docs/architecture.md, checked on every import of the product's source (ast, no imports run).

Ground floor `cell_contract` imports no other package of the project. The node packages import only
`cell_contract`: never each other, never `grasp_cell`. On the top floor, `grasp_cell`'s wings stand in the order
of `WING_FLOOR`; a wing imports only wings on a lower floor (two wings on one floor never import each other);
`cli.py` lists them all.
"""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
GROUND = "cell_contract"
NODE_PACKAGES = ("grasp_sim_node", "heightmap_node", "policy_node", "scripted_policy_node")
TOP = "grasp_cell"
# The top floor's wings, lowest first. A top-level module of grasp_cell other than cli.py is a shared helper (floor 0).
WING_FLOOR = {
    "plots": 0,
    "targeted": 1,
    "bags": 2, "view": 2,
    "cell": 3,
    "envs": 4,
    "baselines": 5, "study": 5, "bench": 5, "evaluate": 5,
    "cli": 6,
}
PROJECT = (GROUND, *NODE_PACKAGES, TOP)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_in(text: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, absolute module) for every import in the source, relative ones resolved; `from a import b` gives a.b."""
    package = module.split(".") if is_package else module.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            module_from = ".".join(base + ([node.module] if node.module else []))
            found += [(node.lineno, f"{module_from}.{alias.name}") for alias in node.names]
    return found


def imports_of(path: Path) -> list[tuple[int, str]]:
    return imports_in(path.read_text(), module_name(path), path.name == "__init__.py")


def unit_of(module: str) -> str | None:
    """The floor unit a module belongs to: a package of the project, `grasp_cell.<wing>`, or None (not ours)."""
    parts = module.split(".")
    if parts[0] not in PROJECT:
        return None
    if parts[0] != TOP:
        return parts[0]
    return f"{TOP}.{parts[1]}" if len(parts) > 1 else TOP


def wing_floor(unit: str, source: Path) -> int:
    wing = unit.split(".", 1)[1]
    if wing in WING_FLOOR:
        return WING_FLOOR[wing]
    if (REPO / TOP / f"{wing}.py").is_file():
        return 0  # a shared helper module at the top level
    if (REPO / TOP / wing).is_dir():
        pytest.fail(f"{source}: wing grasp_cell/{wing}/ has no floor: add it to WING_FLOOR and docs/architecture.md")
    return -1  # a name imported from the package itself (`from grasp_cell import __version__`)


def allowed(importer: str, imported: str, source: Path) -> bool:
    if importer == imported:
        return True
    if importer == GROUND:
        return False
    if importer in NODE_PACKAGES:
        return imported == GROUND
    if imported in (GROUND, *NODE_PACKAGES) or imported == TOP:
        return True  # the top floor may use the node packages' pure cores
    return wing_floor(imported, source) < wing_floor(importer, source)


def source_files():
    for package in PROJECT:
        yield from sorted((REPO / package).rglob("*.py"))


def violations() -> list[str]:
    found = []
    for path in source_files():
        importer = unit_of(module_name(path))
        for line, module in imports_of(path):
            imported = unit_of(module)
            if imported is not None and not allowed(importer, imported, path):
                found.append(f"{path.relative_to(REPO)}:{line}: {importer} imports {module}")
    return found


def test_every_import_respects_the_floor_order():
    assert violations() == []


def test_the_rule_catches_what_it_forbids():
    contract = REPO / GROUND / "grid.py"
    assert not allowed("policy_node", "heightmap_node", contract)  # node packages never import each other
    assert not allowed("scripted_policy_node", "policy_node", contract)
    assert not allowed("policy_node", TOP, contract)
    assert not allowed("heightmap_node", "grasp_cell.plots", contract)
    assert not allowed(GROUND, "policy_node", contract)
    assert not allowed("grasp_cell.cell", "grasp_cell.envs", contract)  # a wing never imports one above it
    assert not allowed("grasp_cell.study", "grasp_cell.bench", contract)  # nor one on its own floor
    assert not allowed("grasp_cell.plots", "grasp_cell.targeted", contract)
    assert allowed("grasp_cell.envs", "grasp_cell.targeted", contract)
    assert allowed("grasp_cell.cli", "grasp_cell.evaluate", contract)
    assert allowed("grasp_cell.targeted", "policy_node", contract)


def test_relative_imports_are_resolved():
    # a relative import counts like the absolute one it stands for
    assert imports_in("from .agent import DQNAgent\n", "policy_node.loop", False) == [(1, "policy_node.agent.DQNAgent")]
    assert imports_in("from ..envs import frame\n", "grasp_cell.cell.run", False) == [(1, "grasp_cell.envs.frame")]
    assert imports_in("from .. import plots\n", "grasp_cell.cell", True) == [(1, "grasp_cell.plots")]
    assert imports_in("import policy_node.agent as a\n", "grasp_cell.cell.run", False) == [(1, "policy_node.agent")]
