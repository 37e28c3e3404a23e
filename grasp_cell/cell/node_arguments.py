"""A node's command line as the launcher builds it: --ros-args with its remap rules and parameters.

Pure: nothing here starts a process (grasp_cell/cell/launcher.py does), so `grasp_cell run` checks a rule before
anything starts.
"""

from __future__ import annotations

from pathlib import Path

from cell_contract import names
from cell_contract.files import atomic_write_text


def ros_args(params: dict | None = None, params_file: str | None = None, namespace: str = "",
             remaps: list[str] | tuple[str, ...] = (), flags_file: Path | None = None) -> list[str]:
    """--ros-args for a node; under `namespace` every name of the cell moves there, the clock included. `remaps`:
    'FROM:=TO' rules. With `flags_file` (written by `write_flags_file`) the parameters come from it instead of -p."""
    args = ["--ros-args"]
    if namespace:
        args += ["-r", f"__ns:={names.namespace_of(namespace)}", *names.clock_remap(namespace)]
    for rule in remaps:
        args += ["-r", rule]
    if params_file:
        args += ["--params-file", str(params_file)]
    if flags_file is not None:
        return args + ["--params-file", str(flags_file)]
    for key, value in (params or {}).items():
        args += ["-p", f"{key}:={value}"]
    return args


def write_flags_file(path: Path, params: dict, params_file: str) -> Path:
    """`params` as a parameters file to pass after the user's `params_file`, so that they win over it.

    A `-p` flag loses to a node-specific section of a --params-file: -p rules join the '/**' section, which a
    node applies first, then every other section that matches it, in the order their patterns first appeared
    (measured with rclpy on Jazzy: test/nodes/test_launcher.py). A pattern first named in a later file comes
    last, so it must be one the user's file does not use; '/**/*' matches every node, and this file goes to one
    node's process only, as its -p flags would.
    """
    import yaml

    try:
        used = set(yaml.safe_load(Path(params_file).read_text()) or {})
    except (OSError, yaml.YAMLError, TypeError, ValueError):
        used = set()  # the node itself reports what is wrong with the file
    pattern = "/**/*"
    while pattern in used:
        pattern = "/**" + pattern
    lines = [f"{pattern}:", "  ros__parameters:"] + [f"    {key}: {_flag_text(key, value)}" for key, value in params.items()]
    return atomic_write_text(path, "\n".join(lines) + "\n")


def _flag_text(key: str, value) -> str:
    """`value` as `-p key:=value` writes it: rcl reads a file's value and a -p rule's with the same YAML typing (1e-4
    a double, true a bool), which PyYAML's own (1e-4 a string) would not reproduce. An empty text is the empty
    string (which `-p key:=` cannot give)."""
    text = str(value)
    if "\n" in text:
        raise ValueError(f"parameter {key}={value!r}: a flag's value must be one line of text")
    return text if text.strip() else '""'


def parse_remap(rule: str, nodes) -> tuple[str, str]:
    """'NODE:FROM:=TO' (`grasp_cell run --remap`) -> (NODE, 'FROM:=TO'); ValueError saying what is wrong."""
    node, sep, remap = rule.partition(":")
    source, arrow, target = remap.partition(":=")
    if not sep or not arrow or not node or not source or not target or ":=" in target:
        raise ValueError(f"remap {rule!r} is not NODE:FROM:=TO (e.g. heightmap_node:camera/color/image_raw:=rgb)")
    if node not in nodes:
        raise ValueError(f"remap {rule!r}: no node {node!r} in this cell; its nodes: {', '.join(nodes)}")
    return node, remap


def cell_remaps(camera_layout: str, rules=(), nodes=()) -> dict[str, list[str]]:
    """Node -> its remap rules: heightmap_node's onto `camera_layout`'s camera topics (names.camera_remaps), then
    the user's 'NODE:FROM:=TO' `rules` (checked against `nodes`). Only nodes with a rule appear."""
    if camera_layout not in names.CAMERA_LAYOUTS:
        raise ValueError(f"camera layout {camera_layout!r} is none of {', '.join(names.CAMERA_LAYOUTS)}")
    remaps = {"heightmap_node": names.camera_remaps(camera_layout)[1::2]} if "heightmap_node" in nodes else {}
    for rule in rules:
        node, remap = parse_remap(rule, nodes)
        remaps.setdefault(node, []).append(remap)
    return {node: list(r) for node, r in remaps.items() if r}
