#!/usr/bin/env python
"""Trains one model on recorded frame pairs.

The command line is sepn_drake.learning.training.main; `python scripts/train.py --help` gives its usage.
"""

import sys

from sepn_drake.learning.training import main

if __name__ == "__main__":
    sys.exit(main())
