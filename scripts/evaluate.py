#!/usr/bin/env python
"""The prediction table and pose-space diagnostics for trained checkpoints.

    python scripts/evaluate.py --checkpoints runs/sepn/best.pt ... --data data/sim \
        [--noisy-data data/noisy] [--config diagrams/sim.yaml] --out outputs/eval
"""

import argparse
import sys

from sepn_drake.config import DIAGRAMS_DIR, ConfigError, load_station_config
from sepn_drake.data.shards import ShardError
from sepn_drake.learning.checkpoints import CheckpointError
from sepn_drake.learning.evaluation import evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoints", nargs="+", required=True)
    parser.add_argument("--data", required=True, help="clean shards (their test split)")
    parser.add_argument("--noisy-data", help="noisy shards (their test split)")
    parser.add_argument("--config", default=str(DIAGRAMS_DIR / "sim.yaml"),
                        help="station config for the per-joint sensitivity renders")
    parser.add_argument("--out", default="outputs/eval")
    parser.add_argument("--pairs", type=int, default=800, help="test pairs per measure")
    args = parser.parse_args()
    test_sets = {"clean": args.data}
    if args.noisy_data:
        test_sets["noisy"] = args.noisy_data
    try:
        evaluate(args.checkpoints, test_sets, load_station_config(args.config), args.out,
                 args.pairs)
    except (CheckpointError, ConfigError, ShardError) as e:  # each names file and fix
        sys.exit(f"evaluate.py: error: {e}")
    print(f"wrote {args.out}/table_one.md, prediction_table.md, prediction_table.csv, "
          "evaluation.json, "
          "masks.png")


if __name__ == "__main__":
    main()
