r"""The evaluate command (``scripts/evaluate.py``): the prediction table and pose-space
diagnostics for trained checkpoints. It sits in experiments because one of its measures is
the servo's own: the pose resolution of the encoder near a development set's goals
(``encoder_resolution``); the rest is ``learning.evaluation``.

    python scripts/evaluate.py --checkpoints runs/sepn/best.pt ... --data data/sim \
        [--noisy-data data/noisy] [--config diagrams/sim.yaml] --out outputs/eval

Without ``--data`` only the pose resolution near the goals of ``--resolution-tasks`` (a
development task set, never diagrams/tasks.yaml) is measured; ``--resolution-tasks ''``
skips it.

``--own-moves TASKS`` measures the finisher and its far-stall recovery alone at the goals
of a task file, clean and noisy (``own_moves_eval``: ``own_moves.md`` in ``--out``/<checkpoint>).
"""

import argparse
import sys
from pathlib import Path

from ..config import DIAGRAMS_DIR, ConfigError, load_station_config
from ..data.shards import ShardError
from ..files import WriteError, write_failure
from ..learning.checkpoints import CheckpointError
from ..learning.evaluation import evaluate
from ..task_set import TaskError
from .encoder_resolution import write_resolution


def _own_moves(args) -> None:
    from ..sim.station import joint_limits, make_station
    from .own_moves_eval import write_own_moves

    try:
        station = make_station(load_station_config(args.config))
        for checkpoint in args.checkpoints:
            out = Path(args.out) / Path(checkpoint).stem
            write_own_moves(checkpoint, args.own_moves, out, args.own_moves_conditions,
                            workers=args.workers, limits=joint_limits(station),
                            station=station)
            print(f"wrote own_moves.md, own_moves.json in {out}")
    except (CheckpointError, ConfigError, TaskError) as e:
        sys.exit(f"evaluate.py: error: {e}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoints", nargs="+", required=True)
    parser.add_argument("--data", help="clean shards (their test split)")
    parser.add_argument("--noisy-data", help="noisy shards (their test split)")
    parser.add_argument("--config", default=str(DIAGRAMS_DIR / "sim.yaml"),
                        help="station config for the per-joint sensitivity renders")
    parser.add_argument("--out", default="outputs/eval")
    parser.add_argument("--pairs", type=int, default=800, help="test pairs per measure")
    parser.add_argument("--resolution-tasks", default=str(DIAGRAMS_DIR / "tasks_dev_seed8.yaml"),
                        help="development task set whose goals the pose resolution is "
                        "measured at ('' = skip)")
    parser.add_argument("--goal-relative", nargs="*", default=[],
                        help="goal-relative estimator checkpoints to measure beside the "
                        "encoders (python -m sepn_drake.learning.goal_relative)")
    parser.add_argument("--readout-samples", type=int, default=120,
                        help="renders a goal for the read-out and the slopes")
    parser.add_argument("--own-moves", default="",
                        help="a task file: measure the finisher from starts U(+-2, 5, 10 deg) "
                        "about its goals, and the recovery from far stalls (own_moves_eval)")
    parser.add_argument("--own-moves-conditions", nargs="+", default=["sim", "noisy"],
                        help="station configs in diagrams/ (sim, noisy) or files")
    parser.add_argument("--workers", type=int, default=1, help="processes for --own-moves")
    args = parser.parse_args(argv)
    if args.own_moves:
        _own_moves(args)
        return
    test_sets = {"clean": args.data} if args.data else {}
    if args.noisy_data:
        test_sets["noisy"] = args.noisy_data
    if Path(args.resolution_tasks or ".").resolve() == (DIAGRAMS_DIR / "tasks.yaml").resolve():
        parser.error("--resolution-tasks: diagrams/tasks.yaml holds the 11 servo tasks, on "
                     "which nothing is chosen; give a development set")
    if not test_sets and not args.resolution_tasks:
        parser.error("nothing to measure: give --data, --resolution-tasks or both")
    try:
        station_config = load_station_config(args.config)
        if args.resolution_tasks:
            write_resolution(args.checkpoints, station_config, args.resolution_tasks, args.out,
                             args.goal_relative, args.readout_samples)
        if test_sets:
            evaluate(args.checkpoints, test_sets, station_config, args.out, args.pairs)
    except (CheckpointError, ConfigError, ShardError, TaskError) as e:  # name file and fix
        sys.exit(f"evaluate.py: error: {e}")
    except WriteError as e:  # a full disk: nothing half-written
        sys.exit("evaluate.py: error: " + write_failure(
            e, "the files written before it are whole", "to measure again (an evaluation "
            "starts over)"))
    written = ["pose_resolution.md", "pose_resolution.json"] if args.resolution_tasks else []
    if test_sets:
        written += ["table_one.md", "prediction_table.md", "prediction_table.csv",
                    "evaluation.json", "masks.png"]
    print(f"wrote {', '.join(written)} in {args.out}")
