"""The layer order of docs/architecture.md, checked on every import of the product's source (ast, no imports run).

Ground layer `cell_contract` imports no other package of the project. The node packages import only
`cell_contract`: never each other, never `grasp_cell`. On the top layer, `grasp_cell`'s wings stand in the order
of `WING_LAYER`; a wing imports only wings on a lower layer (two wings on one layer never import each other);
`cli.py` lists them all. And no import circle among the product's modules: following imports from any module
never leads back to it (imports inside functions count; those under `if TYPE_CHECKING:` do not run).
"""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
GROUND = "cell_contract"
NODE_PACKAGES = ("grasp_sim_node", "heightmap_node", "policy_node", "scripted_policy_node", "cell_executor")
TOP = "grasp_cell"
# The top layer's wings, lowest first. A top-level module of grasp_cell other than cli.py is a shared helper (layer 0).
WING_LAYER = {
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


def type_checking_only(tree: ast.AST) -> set[int]:
    """ids of the statements under `if TYPE_CHECKING:` (imports for annotations alone, never run)."""
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            ids.update(id(inner) for statement in node.body for inner in ast.walk(statement))
    return ids


def imports_in(text: str, module: str, is_package: bool, runtime_only: bool = False) -> list[tuple[int, str]]:
    """(line, absolute module) for every import in the source, relative ones resolved; `from a import b` gives a.b.
    `runtime_only`: without the imports under `if TYPE_CHECKING:`."""
    package = module.split(".") if is_package else module.split(".")[:-1]
    tree = ast.parse(text)
    skipped = type_checking_only(tree) if runtime_only else set()
    found = []
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            module_from = ".".join(base + ([node.module] if node.module else []))
            found += [(node.lineno, f"{module_from}.{alias.name}") for alias in node.names]
    return found


def imports_of(path: Path, runtime_only: bool = False) -> list[tuple[int, str]]:
    return imports_in(path.read_text(), module_name(path), path.name == "__init__.py", runtime_only)


def unit_of(module: str) -> str | None:
    """The layer unit a module belongs to: a package of the project, `grasp_cell.<wing>`, or None (not ours)."""
    parts = module.split(".")
    if parts[0] not in PROJECT:
        return None
    if parts[0] != TOP:
        return parts[0]
    return f"{TOP}.{parts[1]}" if len(parts) > 1 else TOP


def wing_layer(unit: str, source: Path) -> int:
    wing = unit.split(".", 1)[1]
    if wing in WING_LAYER:
        return WING_LAYER[wing]
    if (REPO / TOP / f"{wing}.py").is_file():
        return 0  # a shared helper module at the top level
    if (REPO / TOP / wing).is_dir():
        pytest.fail(f"{source}: wing grasp_cell/{wing}/ has no layer: add it to WING_LAYER and docs/architecture.md")
    return -1  # a name imported from the package itself (`from grasp_cell import __version__`)


def allowed(importer: str, imported: str, source: Path) -> bool:
    if importer == imported:
        return True
    if importer == GROUND:
        return False
    if importer in NODE_PACKAGES:
        return imported == GROUND
    if imported in (GROUND, *NODE_PACKAGES) or imported == TOP:
        return True  # the top layer may use the node packages' pure cores
    return wing_layer(imported, source) < wing_layer(importer, source)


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


def test_every_import_respects_the_layer_order():
    assert violations() == []


def test_the_rule_catches_what_it_forbids():
    contract = REPO / GROUND / "grid.py"
    assert not allowed("policy_node", "heightmap_node", contract)  # node packages never import each other
    assert not allowed("scripted_policy_node", "policy_node", contract)
    assert not allowed("cell_executor", "policy_node", contract)
    assert not allowed("policy_node", TOP, contract)
    assert not allowed("heightmap_node", "grasp_cell.plots", contract)
    assert not allowed(GROUND, "policy_node", contract)
    assert not allowed("grasp_cell.cell", "grasp_cell.envs", contract)  # a wing never imports one above it
    assert not allowed("grasp_cell.study", "grasp_cell.bench", contract)  # nor one on its own layer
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


def module_graph() -> dict[str, set[str]]:
    """Every product module -> the product modules it imports at run time (a name imported from a module counts
    as that module: `from grasp_cell.cell.run import RunSpec` -> grasp_cell.cell.run)."""
    paths = {module_name(path): path for path in source_files()}
    graph = {}
    for module, path in paths.items():
        targets = set()
        for _, imported in imports_of(path, runtime_only=True):
            parts = imported.split(".")
            while parts and ".".join(parts) not in paths:
                parts.pop()
            if parts and ".".join(parts) != module:
                targets.add(".".join(parts))
        graph[module] = targets
    return graph


def import_circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The circles of `graph`: each group of modules that reach each other (strongly connected components,
    Tarjan's algorithm), sorted, with more than one module or a module importing itself."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for child in sorted(graph.get(node, ())):
            if child not in index:
                visit(child)
                low[node] = min(low[node], low[child])
            elif child in stack:
                low[node] = min(low[node], index[child])
        if low[node] == index[node]:  # the root of a group: it and what is above it on the stack
            group = stack[stack.index(node):]
            del stack[stack.index(node):]
            if len(group) > 1 or node in graph.get(node, ()):
                circles.append(sorted(group))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(circles)


def test_no_import_circle_among_the_product_modules():
    assert import_circles(module_graph()) == []


def test_the_circle_finder_finds_circles():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"d", "e"}, "f": {"a"}}
    assert import_circles(graph) == [["a", "b", "c"], ["e"]]
    assert import_circles({"a": {"b"}, "b": set()}) == []
    # the two that stood in the house: the cell runner and the fleet, the arm and the backdrop
    assert import_circles({"grasp_cell.cell.run": {"grasp_cell.cell.fleet"},
                           "grasp_cell.cell.fleet": {"grasp_cell.cell.run"}}) == [["grasp_cell.cell.fleet",
                                                                                   "grasp_cell.cell.run"]]


def test_imports_for_annotations_only_are_no_circle():
    source = "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .agent import DQNAgent\n"
    assert imports_in(source, "policy_node.checkpoint", False) == [(1, "typing.TYPE_CHECKING"),
                                                                   (3, "policy_node.agent.DQNAgent")]
    assert imports_in(source, "policy_node.checkpoint", False, runtime_only=True) == [(1, "typing.TYPE_CHECKING")]
    # a lazy import inside a function runs, so it counts
    assert imports_in("def f():\n    from .agent import DQNAgent\n", "policy_node.checkpoint", False,
                      runtime_only=True) == [(2, "policy_node.agent.DQNAgent")]
