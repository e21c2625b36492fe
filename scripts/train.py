#!/usr/bin/env python
"""Trains one model on recorded frame pairs.

Its command line: sepn_drake.learning.training.main (`python scripts/train.py --help`).
"""

import sys

from sepn_drake.learning.training import main

if __name__ == "__main__":
    sys.exit(main())
