#!/usr/bin/env python
"""Servo every (model, method, task) combination and summarise.

    python scripts/servo_sweep.py --models oracle model.pt --methods gn,backprop \
        --tasks diagrams/tasks.yaml --config diagrams/sim.yaml --out outputs/sweep --workers 2

Rerunning the same command after a crash or kill -9 keeps the finished runs and does the
rest. ``--shard i/n`` (or RANK / WORLD_SIZE under torchrun) runs every n-th job from i;
``--out outputs/sweep --merge shard0 shard1 ...`` merges shard folders into one summary.
"""

from sepn_drake.control.sweep import main

if __name__ == "__main__":
    main()
