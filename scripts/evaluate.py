#!/usr/bin/env python
"""The prediction table and pose-space diagnostics for trained checkpoints.

Its command line: sepn_drake.experiments.evaluate.main (`python scripts/evaluate.py --help`).
"""

from sepn_drake.experiments.evaluate import main

if __name__ == "__main__":
    main()
