"""Group py-spy's raw stacks of one cell's node processes into the parts of an action.

Input: a directory with `<node>.raw` (`py-spy record --rate 40 --idle --threads --format raw`, one per node
process) and the run directory's attempts.csv. Each sample is one 25 ms look at one thread, idle or not, so a
thread's share of samples is its share of wall time. A stack is put in the first category whose function it
holds (RULES, in order); start-up (imports, building the node) is left out of the shares.

    python results/cell-profile/group_stacks.py PROFILE_DIR RUN_DIR [--json OUT]
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import Counter, defaultdict
from pathlib import Path

START_UP = ("__init__ (", "<module> (", "_find_and_load")
# (node, thread, category, function names any of which puts a stack there), first match wins
RULES = (
    ("grasp_sim_node", "primitives", "render of s'", ("RGBDCamera.render",)),
    ("grasp_sim_node", "primitives", "IK", ("PandaArm.solve_ik",)),
    ("grasp_sim_node", "primitives", "publishing s'", ("_publish_state",)),
    ("grasp_sim_node", "primitives", "physics (stepping)", ("GraspCell.grasp", "GraspCell.push", "GraspCell.step",
                                                            "PandaArm.move_to", "settle")),
    ("policy_node", "MainThread", "decision", ("ActingMixin.decide", "DQNAgent.decide")),
    # before the learner thread, the update ran on the main thread after the command was sent
    ("policy_node", "MainThread", "update", ("DQNAgent.learn", "LearningMixin.learn")),
    ("policy_node", "MainThread", "receiving a state", ("PolicyNode._on_image", "_on_heightmap", "on_state")),
    ("policy_node", "learner", "checkpoint", ("save_checkpoint", "CheckpointMixin.save", "Checkpoint")),
    ("policy_node", "learner", "update", ("LearningMixin.learn",)),
    ("heightmap_node", "MainThread", "projection", ("Projector.heightmaps",)),
    ("heightmap_node", "MainThread", "decoding and publishing", ("HeightmapNode._process", "HeightmapNode._on_")),
)


def read_raw(path: Path):
    """(thread name, stack text, samples) of each line of a py-spy raw file."""
    for line in path.read_text(errors="replace").splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack or not count.isdigit():
            continue
        head = stack.split(";", 1)[0]  # 'thread (TID): NAME'
        thread = head.split(": ", 1)[1] if ": " in head else head
        yield thread, stack, int(count)


def category(node: str, thread: str, stack: str) -> str:
    for rule_node, rule_thread, name, functions in RULES:
        if rule_node == node and thread.startswith(rule_thread) and any(f in stack for f in functions):
            return name
    if any(marker in stack for marker in START_UP) and "spin" not in stack and "Thread.run" not in stack:
        return "start-up"
    return "waiting"


def group(profile_dir: Path) -> dict:
    shares = {}
    for raw in sorted(profile_dir.glob("*.raw")):
        node = raw.stem
        counts: dict[str, Counter] = defaultdict(Counter)
        for thread, stack, samples in read_raw(raw):
            counts[thread.split(" ")[0]][category(node, thread, stack)] += samples
        for thread, counter in counts.items():
            running = sum(n for name, n in counter.items() if name != "start-up")
            if running:
                shares[f"{node}/{thread}"] = {"samples": running, "seconds": running / 40.0, "share": {
                    name: round(n / running, 3) for name, n in counter.most_common() if name != "start-up"}}
    return shares


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("profile_dir", type=Path)
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    with open(args.run_dir / "attempts.csv") as handle:
        rows = list(csv.DictReader(handle))
    actions = len(rows)
    shares = group(args.profile_dir)
    print(f"{actions} actions ({sum(r.get('primitive') == 'grasp' for r in rows)} grasps)")
    for thread, entry in shares.items():
        print(f"{thread}: {entry['seconds']:.1f} s sampled after start-up")
        for name, share in entry["share"].items():
            print(f"  {name:28s} {100 * share:5.1f} %  {1e3 * share * entry['seconds'] / actions:7.1f} ms per action")
    if args.json:
        args.json.write_text(json.dumps({"actions": actions, "threads": shares}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
