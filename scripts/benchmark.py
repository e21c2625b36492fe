#!/usr/bin/env python
"""Measures sepn_drake's speed in one run and writes the numbers as JSON.

    python scripts/benchmark.py [--json benchmarks.json] [--quick] [--only NAME ...]
"""

from sepn_drake.benchmarks.run import main

if __name__ == "__main__":
    main()
