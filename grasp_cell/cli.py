"""`grasp_cell`: the umbrella command. Each subcommand's module owns its arguments (`add_arguments`) and
its `main(args)`; this file only lists them."""

from __future__ import annotations

import argparse
import importlib
import signal
import sys

# (subcommand, module, one-line help), in the order `grasp_cell --help` shows them
SUBCOMMANDS = (
    ("bench", "grasp_cell.bench.bench",
     "performance figures as JSON on stdout"),
    ("run", "grasp_cell.cell.run",
     "the whole cell in one command, with a progress bar"),
    ("study", "grasp_cell.study.driver",
     "the replay-tail study with a shift: novelty and conflict protocols, frozen probes, paired seeds, 95 %% CIs"),
    ("experiment", "grasp_cell.study.experiment",
     "the first replay-tail study (train then mixed objects, mean +- std over seeds), kept to reproduce its tables"),
    ("screen", "grasp_cell.study.screen",
     "score learner settings offline on a finished run's experiences (how well Q predicts each grasp before training on it)"),
    ("evaluate", "grasp_cell.evaluate.evaluate",
     "the benchmark: a frozen policy, a floor or the oracle on scene files or random clutter, VPG's metrics with 95 %% CIs"),
    ("export-model", "grasp_cell.evaluate.export",
     "the network alone of a checkpoint (no replay memory), e.g. into models/default/"),
    ("record", "grasp_cell.bags.record",
     "record the cell's topics into a rosbag2 bag"),
    ("dataset", "grasp_cell.bags.dataset",
     "turn recorded bags into (s, a, outcome, s') transitions"),
    ("baselines", "grasp_cell.baselines.train",
     "SB3 DQN / DDPG and the cell's pixel DQN on GraspCell-v0, success ratio at checkpoints (the targeted-shape paper's protocol)"),
    ("identify", "grasp_cell.targeted.identify",
     "train the shape identifier on sim ground truth and score it on held-out scenes (plain and recoloured)"),
    ("targeted-benchmark", "grasp_cell.evaluate.targeted",
     "the targeted test: a frozen policy on random-colour scenes, a target per scene, several test seeds disjoint from "
     "the training and selection seeds, 95 %% CIs over seeds"),
    ("targeted-metrics", "grasp_cell.targeted.metrics",
     "the targeted-shape paper's success ratio and time to grasp from a targeted run directory (outcomes.csv)"),
)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """Every subcommand with its arguments; with `only`, the arguments of that one alone (a name that is no
    subcommand: none), so its module is the only one imported (others bring torch and PyBullet, seconds each)."""
    parser = argparse.ArgumentParser(prog="grasp_cell", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    for name, module_name, help_text in SUBCOMMANDS:
        sub = commands.add_parser(name, help=help_text)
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
