#!/usr/bin/env python
"""Servo every (model, method, task) combination and summarise.

Its command line: sepn_drake.control.sweep.main (`python scripts/servo_sweep.py --help`).
"""

from sepn_drake.control.sweep import main

if __name__ == "__main__":
    main()
