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

import sys

from sepn_drake.learning.training import main

if __name__ == "__main__":
    sys.exit(main())
