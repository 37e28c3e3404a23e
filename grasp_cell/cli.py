"""`grasp_cell`: the umbrella command.

For developers: each subcommand's module owns its arguments (`add_arguments`) and its `main(args)`; this file only
lists them, and imports only the module of the subcommand it runs (the others bring torch and PyBullet, seconds
each). Users never see this docstring: `grasp_cell --help` shows `description()` (SUMMARY, START_WITH and
COMMAND_GROUPS).
"""

from __future__ import annotations

import argparse
import importlib
import shutil
import signal
import sys
import textwrap

SUMMARY = ("A simulated robotic grasping cell that you drive like a real one: ROS 2 nodes (a PyBullet Panda cell, a "
           "heightmap projection, a pixel-wise DQN that learns online) meeting over DDS, and the tools to run, evaluate "
           "and study them.")
START_WITH = """\
start with:
  grasp_cell evaluate --clutter 10 --runs 3 --model default
      the shipped network on three scenes of 10 blocks: the benchmark's table
  grasp_cell run --attempts 30
      the cell learning from scratch, recorded in a run directory under runs/
  grasp_cell <command> --help
      every option of a command, with its default"""

# (group title, ((subcommand, module, one-line help), ...)), in the order `grasp_cell --help` shows them
COMMAND_GROUPS = (
    ("run a cell", (
        ("run", "grasp_cell.cell.run",
         "the whole cell in one command (sim, heightmaps, policy), with a progress bar; also targeted grasping and "
         "fleets of cells"),
        ("view", "grasp_cell.view.view",
         "watch a cell learn in Rerun (camera, point cloud, heightmaps, Q maps, actions, outcomes): live in a browser, "
         "or from a bag or run directory; needs the view extra"),
    )),
    ("evaluate", (
        ("evaluate", "grasp_cell.evaluate.evaluate",
         "the benchmark: a frozen policy, a floor or the oracle on scene files or random clutter, VPG's metrics with "
         "95 % CIs"),
        ("targeted-benchmark", "grasp_cell.evaluate.targeted_benchmark",
         "the targeted test: a frozen policy on random-colour scenes, a target per scene, several test seeds disjoint "
         "from the training and selection seeds, 95 % CIs over seeds"),
        ("targeted-metrics", "grasp_cell.targeted.targeted_metrics",
         "the targeted-shape paper's success ratio and time to grasp from a targeted run directory (outcomes.csv)"),
    )),
    ("study", (
        ("study", "grasp_cell.study.driver",
         "the replay-tail study with a shift: novelty and conflict protocols, frozen probes, paired seeds, 95 % CIs"),
        ("experiment", "grasp_cell.study.first_study",
         "the first replay-tail study (train then mixed objects, mean +- std over seeds), kept to reproduce its tables"),
        ("screen", "grasp_cell.study.screen",
         "score learner settings offline on a finished run's experiences (how well Q predicts each grasp before "
         "training on it)"),
        ("baselines", "grasp_cell.baselines.train",
         "SB3 DQN / DDPG and the cell's pixel DQN on GraspCell-v0, success ratio at checkpoints (the targeted-shape "
         "paper's protocol)"),
    )),
    ("data", (
        ("record", "grasp_cell.bags.record",
         "record a running cell's topics into a rosbag2 bag"),
        ("dataset", "grasp_cell.bags.dataset",
         "turn recorded bags into (s, a, outcome, s') transitions"),
    )),
    ("develop", (
        ("identify", "grasp_cell.targeted.identify",
         "train the shape identifier on sim ground truth and score it on held-out scenes (plain and recoloured)"),
        ("export-model", "grasp_cell.evaluate.export",
         "the network alone of a checkpoint (no replay memory), e.g. into models/default/"),
        ("bench", "grasp_cell.bench.command",
         "performance figures as JSON on stdout"),
    )),
)
SUBCOMMANDS = tuple(command for _, commands in COMMAND_GROUPS for command in commands)


def description(width: int | None = None) -> str:
    """What `grasp_cell --help` says above its options: what the tool does, the commands to start with, and the
    subcommands by group, wrapped to the terminal as argparse wraps its own help."""
    width = width or max(60, min(shutil.get_terminal_size().columns, 120) - 2)
    name_width = max(len(name) for name, _, _ in SUBCOMMANDS) + 4
    lines = [*textwrap.wrap(SUMMARY, width), "", START_WITH, ""]
    for title, commands in COMMAND_GROUPS:
        lines.append(f"{title}:")
        for name, _, help_text in commands:
            wrapped = textwrap.wrap(help_text, width - name_width - 2) or [""]
            lines.append(f"  {name:<{name_width}}{wrapped[0]}")
            lines += [" " * (name_width + 2) + line for line in wrapped[1:]]
        lines.append("")
    return "\n".join(lines).rstrip()


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """Every subcommand with its arguments; with `only`, the arguments of that one alone (a name that is no
    subcommand: none), so its module is the only one imported (others bring torch and PyBullet, seconds each)."""
    parser = argparse.ArgumentParser(prog="grasp_cell", usage="%(prog)s [-h] <command> ...", description=description(),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    # the subcommands are listed by group in the description, so argparse's flat list of them is suppressed; `prog` keeps
    # the custom usage line out of each subcommand's own usage
    commands = parser.add_subparsers(dest="command", required=True, metavar="<command>", help=argparse.SUPPRESS,
                                     prog=parser.prog)
    for name, module_name, _ in SUBCOMMANDS:
        sub = commands.add_parser(name)
        if only is None or name == only:
            importlib.import_module(module_name).add_arguments(sub)
        sub.set_defaults(handler=module_name)
    return parser


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv=None) -> int:
    # SIGTERM (timeout, a service manager, a container stop) stops a command as Ctrl-C does: its finally
    # blocks stop the nodes it started, which run in their own process groups and would otherwise be left
    # behind. A subcommand with its own handling (record, study) installs it over this one.
    signal.signal(signal.SIGTERM, _interrupt)
    argv = sys.argv[1:] if argv is None else list(argv)
    # the top level has no options of its own, so the first word that is not one names the subcommand
    chosen = next((word for word in argv if not word.startswith("-")), "")
    args = build_parser(only=chosen).parse_args(argv)
    return int(importlib.import_module(args.handler).main(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
