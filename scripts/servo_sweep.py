#!/usr/bin/env python
"""Servo every (model, method, task) combination and summarise.

Its command line: sepn_drake.experiments.sweep.main (`python scripts/servo_sweep.py --help`).
"""

from sepn_drake.experiments.sweep import main

if __name__ == "__main__":
    main()
