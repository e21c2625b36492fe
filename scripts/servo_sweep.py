#!/usr/bin/env python
"""Servo every (model, method, task) combination and summarise.

    python scripts/servo_sweep.py --models oracle model.pt --methods gn,backprop \
        --tasks diagrams/tasks.yaml --config diagrams/sim.yaml --out outputs/sweep --workers 2
"""

from sepn_drake.sweep import main

if __name__ == "__main__":
    main()
