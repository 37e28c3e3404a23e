"""`grasp_cell`: the umbrella command (run, experiment, bench, record, dataset)."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="grasp_cell", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    bench = commands.add_parser("bench", help="performance figures as JSON on stdout")
    bench.add_argument("--only", nargs="*", choices=("sim", "heightmap", "policy", "transport"), help="sections to run")
    bench.add_argument("--soak", action="store_true", help="only the soak: the whole cell for --soak-attempts grasp "
                       "attempts, node RSS / file descriptors sampled from /proc, leaked processes checked")
    bench.add_argument("--soak-attempts", type=int, default=5000, help="soak length in grasp attempts (default 5000)")
    bench.add_argument("--soak-replay-capacity", type=int, default=1000,
                       help="the policy's replay_capacity during the soak (default 1000: fills early)")
    bench.set_defaults(handler="grasp_cell.bench")

    run = commands.add_parser("run", help="the whole cell in one command, with a progress bar")
    run.add_argument("--attempts", type=int, default=200, help="grasp attempts to run (default 200)")
    run.add_argument("--replay", help="replay strategy: none|uniform|prioritized|tail|tail_prioritized (default: the "
                     "policy's parameter, tail)")
    run.add_argument("--seed", type=int, help="seed of the sim and the policy (default: their parameters, 0)")
    run.add_argument("--params", help="ROS parameter YAML file (node name -> ros__parameters)")
    run.add_argument("--out", default="runs", help="directory that holds run directories (default runs/)")
    run.add_argument("--name", help="run directory name (default: replay-seed-timestamp)")
    run.add_argument("--object-set", choices=("train", "novel", "mixed"), help="default: the sim's parameter, train")
    run.add_argument("--domain-id", type=int, help="DDS domain (default: a private one)")
    run.add_argument("--resume", action="store_true", help="resume from the run directory's checkpoint")
    run.add_argument("--record", action="store_true", help="also record a rosbag2 (MCAP) bag into the run directory")
    run.set_defaults(handler="grasp_cell.run")

    experiment = commands.add_parser("experiment", help="the replay-tail study (strategies x seeds, floors, novelty)")
    experiment.add_argument("--protocol", help="YAML file with protocol fields (attempts, seeds, strategies, ...)")
    experiment.add_argument("--attempts", type=int, help="grasp attempts per run (default 2000)")
    experiment.add_argument("--seeds", type=int, nargs="+", help="seeds (default 0 1 2)")
    experiment.add_argument("--strategies", nargs="+", help="replay strategies (default tail prioritized uniform)")
    experiment.add_argument("--floors", nargs="*", help="floors to run: random heuristic (default both)")
    experiment.add_argument("--novelty-after", dest="novelty_after", type=int, help="default: half of attempts")
    experiment.add_argument("--novelty-set", dest="novelty_set", choices=("train", "novel", "mixed"))
    experiment.add_argument("--num-objects", dest="num_objects", type=int)
    experiment.add_argument("--out", default="runs/study", help="study directory (default runs/study)")
    experiment.add_argument("--parallel", type=int, default=1, help="cells at once, each on its own DDS domain")
    experiment.add_argument("--record", action="store_true", help="bag every run")
    experiment.set_defaults(handler="grasp_cell.experiment")

    record = commands.add_parser("record", help="record the cell's topics into a rosbag2 bag")
    record.add_argument("-o", "--output", default=None, help="bag directory (default: bag-<timestamp>)")
    record.add_argument("--storage", default="mcap", choices=("mcap", "sqlite3"))
    record.add_argument("--topics", nargs="*", help="topics to record (default: camera, heightmaps, commands, "
                        "outcomes, joint states, scene, metrics, clock)")
    record.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    record.add_argument("--domain-id", type=int, help="DDS domain of the cell (default: ROS_DOMAIN_ID)")
    record.set_defaults(handler="grasp_cell.record")

    dataset = commands.add_parser("dataset", help="turn recorded bags into (s, a, outcome, s') transitions")
    dataset.add_argument("bags", nargs="+", help="bag directories (MCAP or sqlite3)")
    dataset.add_argument("--npz", help="also export the transitions as a compressed .npz")
    dataset.add_argument("--prefill", metavar="DIR", help="write a policy checkpoint whose replay memory holds the "
                         "transitions (start policy_node with -p init_checkpoint:=DIR)")
    dataset.set_defaults(handler="grasp_cell.dataset")
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    module = __import__(args.handler, fromlist=["main"])
    return int(module.main(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
