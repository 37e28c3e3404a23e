"""`grasp_cell`: the umbrella command (run, experiment, bench, record, dataset, baselines)."""

from __future__ import annotations

import argparse
import sys

from cell_contract.shapes import SHAPES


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
    run.add_argument("--target-shape", choices=SHAPES,
                     help="targeted mode: the sim keeps at least one such object in every scene, the policy gets +1 for it "
                     "and -1 for another object; implies grasp-only (see --pushes)")
    run.add_argument("--retarget", action="store_true", help="targeted mode: every new scene draws its own target "
                     "among the object set's shapes (needs --target-shape, which only switches targeted mode on); trains one network "
                     "for any target")
    run.add_argument("--random-colours", action="store_true", help="every object a random colour instead of its "
                     "shape's own (tests whether a policy sees shapes or colours)")
    run.add_argument("--identifier", help="shape identifier file (grasp_cell identify): the policy's observations carry "
                     "the target mask from it (5-channel network)")
    run.add_argument("--pushes", action="store_true", help="targeted mode: keep pushes (by default a targeted run is "
                     "grasp-only: with one target per scene a push series is worth as much as the target grasp)")
    run.add_argument("--eval-from", metavar="CHECKPOINT_DIR", help="test a frozen policy: start from this checkpoint, "
                     "greedy, no learning")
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
    experiment.add_argument("--summary-only", action="store_true", help="run nothing: tabulate and plot the runs of "
                            "the protocol that have outcomes (e.g. a subset of seeds or strategies)")
    experiment.set_defaults(handler="grasp_cell.experiment")

    screen = commands.add_parser("screen", help="score learner settings offline on a finished run's experiences "
                                 "(how well Q predicts each grasp before training on it)")
    screen.add_argument("run", help="run directory (its checkpoints/ replay file), checkpoint directory or replay-*.npz")
    screen.add_argument("--setting", action="append", metavar="NAME=VALUE,...",
                        help="agent parameters to change, e.g. lr=3e-4,batch_size=8; repeat to compare several; "
                        "an empty string = the recorded run's own config (default: only that)")
    screen.add_argument("--experiences", type=int, default=0, help="replay only the first N experiences (0 = all)")
    screen.add_argument("--window", type=int, default=500, help="experiences per scored window (default 500)")
    screen.add_argument("--parallel", type=int, default=1, help="settings screened at once, one process (1 thread) each")
    screen.add_argument("--out", help="also write the full report as JSON")
    screen.set_defaults(handler="grasp_cell.learner_screen")

    record = commands.add_parser("record", help="record the cell's topics into a rosbag2 bag")
    record.add_argument("-o", "--output", default=None, help="bag directory (default: bag-<timestamp>)")
    record.add_argument("--storage", default="mcap", choices=("mcap", "sqlite3"))
    record.add_argument("--topics", nargs="*", help="topics to record (default: camera, heightmaps, commands, "
                        "outcomes, joint states, scene, metrics, clock, tf, robot description)")
    record.add_argument("--compressed", action="store_true", help="record the camera's compressed images "
                        "(camera/color/image_raw/compressed, camera/depth/image_raw/compressedDepth) instead of the raw ones")
    record.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    record.add_argument("--domain-id", type=int, help="DDS domain of the cell (default: ROS_DOMAIN_ID)")
    record.set_defaults(handler="grasp_cell.record")

    dataset = commands.add_parser("dataset", help="turn recorded bags into (s, a, outcome, s') transitions")
    dataset.add_argument("bags", nargs="+", help="bag directories (MCAP or sqlite3)")
    dataset.add_argument("--npz", help="also export the transitions as a compressed .npz")
    dataset.add_argument("--prefill", metavar="DIR", help="write a policy checkpoint whose replay memory holds the "
                         "transitions (start policy_node with -p init_checkpoint:=DIR)")
    dataset.set_defaults(handler="grasp_cell.dataset")

    baselines = commands.add_parser("baselines", help="SB3 DQN / DDPG and the cell's pixel DQN on GraspCell-v0, "
                                    "success ratio at checkpoints (the shape report's protocol)")
    baselines.add_argument("--algo", required=True, choices=("dqn", "ddpg", "cell_dqn"),
                           help="dqn: SB3 DQN (discrete, CnnPolicy); ddpg: SB3 DDPG (continuous, CnnPolicy); "
                           "cell_dqn: policy_node's pixel-wise DQN")
    baselines.add_argument("--timesteps", type=int, default=2000, help="training attempts, one per env step (default 2000)")
    baselines.add_argument("--target-shape", default="cube", help="shape rewarded +1 (others -1); '' = untargeted (default cube)")
    baselines.add_argument("--object-set", default="mixed", choices=("train", "novel", "mixed"), help="default mixed")
    baselines.add_argument("--num-objects", type=int, default=8, help="objects per scene (default 8)")
    baselines.add_argument("--max-actions", type=int, default=5, help="attempts per episode (default 5)")
    baselines.add_argument("--target-mask", default="none",
                           help="observation target-mask channel: none | truth | identifier:<path> (default none)")
    baselines.add_argument("--eval-every", type=int, default=0, help="evaluate every K attempts (default timesteps/4)")
    baselines.add_argument("--eval-episodes", type=int, default=20, help="test episodes per run (default 20)")
    baselines.add_argument("--eval-runs", type=int, default=3, help="test runs per checkpoint (default 3)")
    baselines.add_argument("--seed", type=int, default=0)
    baselines.add_argument("--out", default="results/baselines", help="CSV / JSON / PNG directory (default results/baselines)")
    baselines.add_argument("--model-dir", default="runs/baselines", help="where trained models go ('' = not saved)")
    baselines.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    baselines.add_argument("--no-progress", action="store_true", help="no progress bar")
    baselines.set_defaults(handler="grasp_cell.baselines")

    identify = commands.add_parser("identify", help="train the shape identifier on sim ground truth and score it on "
                                   "held-out scenes (plain and recoloured)")
    identify.add_argument("--weights", default="runs/identifier/shape_identifier.pt",
                          help="identifier file to write (default runs/identifier/shape_identifier.pt)")
    identify.add_argument("--metrics", default="results/identifier/metrics.json",
                          help="held-out metrics JSON (default results/identifier/metrics.json)")
    identify.add_argument("--train-scenes", type=int, help="training scenes (default 240)")
    identify.add_argument("--heldout-scenes", type=int, help="held-out scenes, another sim seed (default 60)")
    identify.add_argument("--steps", type=int, help="optimizer steps (default 2000)")
    identify.add_argument("--object-set", choices=("train", "novel", "mixed"), help="default mixed")
    identify.add_argument("--num-objects", type=int, help="objects per scene (default 8)")
    identify.add_argument("--recolour-probability", type=float,
                          help="per object and training sample: replace its hue (default 0.5)")
    identify.add_argument("--seed", type=int, help="network init and augmentation seed (default 0)")
    identify.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    identify.add_argument("--quiet", action="store_true", help="no progress bars")
    identify.add_argument("--rescore", action="store_true", help="no training: score the existing --weights file again on "
                          "its protocol's held-out scenes and refresh those entries of --metrics")
    identify.add_argument("--min-blob-cells", type=int, help="target_mask drops same-class fragments smaller than this "
                          "(default 100); with --rescore: change an existing file's setting, written to --weights-out")
    identify.add_argument("--weights-out", help="with --rescore --min-blob-cells: where the changed file goes")
    identify.set_defaults(handler="grasp_cell.identifier")

    targeted = commands.add_parser("targeted-metrics", help="the shape report's success ratio and time to grasp "
                                   "from a targeted run directory (outcomes.csv)")
    targeted.add_argument("run_dir", help="run directory of `grasp_cell run --target-shape ...`")
    targeted.add_argument("--episodes", type=int, default=50, help="episodes per test run / block (default 50)")
    targeted.add_argument("--tests", type=int, default=0,
                          help="score only the first TESTS blocks as test runs (a frozen-policy run; 0 = every block)")
    targeted.add_argument("--ts", type=int, help="the `ts` column: training attempts of the tested policy "
                          "(default: grasp attempts so far at each block's end, a training curve)")
    targeted.add_argument("--algo", default="DQN-targeted", help="the `algo` column (default DQN-targeted)")
    targeted.add_argument("--out", help="directory for success.csv, episodes.csv, targeted.json and the PNG "
                          "(default: the run directory)")
    targeted.set_defaults(handler="grasp_cell.targeted_metrics")
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    module = __import__(args.handler, fromlist=["main"])
    return int(module.main(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
