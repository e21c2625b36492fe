#!/usr/bin/env python
"""Servo every (model, method, task) combination and summarise.

    python scripts/servo_sweep.py --models oracle model.pt --methods gn,backprop \
        --tasks diagrams/tasks.yaml --config diagrams/sim.yaml --out outputs/sweep --workers 2
"""

import sys

from sepn_drake.config import ConfigError
from sepn_drake.control.sweep import main
from sepn_drake.control.tasks import TaskError
from sepn_drake.learning.checkpoints import CheckpointError

if __name__ == "__main__":
    try:
        main()
    except (CheckpointError, ConfigError, TaskError, FileNotFoundError) as e:
        sys.exit(f"servo_sweep.py: error: {e}")
