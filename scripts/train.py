#!/usr/bin/env python
"""Trains one model on recorded frame pairs.

    python scripts/train.py --model sepn --data data/sim --out runs/sepn
    python scripts/train.py --model flow_ja --data data/sim --out runs/flow_ja \\
        --config configs/train_paper.yaml --iterations 1000
    torchrun --nproc_per_node 2 scripts/train.py --model sepn --data data/sim --out runs/sepn

Every setting lives in the config file (``sepn_drake.learning.train_config.TrainConfig``;
default configs/train_cpu.yaml); --model and --iterations override its model.kind and
iterations. A config of your own names the file it builds on (``base: train_cpu.yaml``,
relative to it) and holds only what it changes; without ``base:`` every setting it leaves
out is TrainConfig's default (the paper's recipe).
Running again into the same --out resumes from its last.pt.
"""

import argparse
import sys
from pathlib import Path

from sepn_drake.config import ConfigError
from sepn_drake.data.shards import ShardError
from sepn_drake.learning.checkpoints import CheckpointError
from sepn_drake.learning.models import KINDS
from sepn_drake.learning.train_config import load_train_config
from sepn_drake.learning.training import TrainingDiverged, train, training_datasets

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "train_cpu.yaml"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True, choices=KINDS)
    parser.add_argument("--data", required=True, type=Path, help="directory of shards")
    parser.add_argument("--out", required=True, type=Path, help="run directory")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--iterations", type=int, help="overrides the config's iterations")
    parser.add_argument("--skip-bad", action="store_true",
                        help="leave out unreadable shards with a warning instead of stopping")
    args = parser.parse_args(argv)
    try:
        config = load_train_config(args.config)
        config.model.kind = args.model
        if args.iterations is not None:
            config.iterations = args.iterations
        config.validate()
        train_set, val_set = training_datasets(config, args.data, args.skip_bad)
        result = train(config, train_set, val_set, args.out)
    except (ConfigError, ShardError, ValueError, CheckpointError, TrainingDiverged) as e:
        print(f"train.py: error: {e}", file=sys.stderr)
        return 1
    if result.best_iteration:
        print(f"done: {result.iteration} iterations; best validation score "
              f"{result.best_val_loss:.6g} ({config.select_by}) at iteration "
              f"{result.best_iteration} ({result.best}); last: {result.last}")
    else:
        print(f"done: {result.iteration} iterations, no best.pt yet (select_from "
              f"{config.select_from}); last: {result.last}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
