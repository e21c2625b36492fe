#!/usr/bin/env python
"""Builds the Baxter station, runs a short scripted arm motion, writes pictures and a replay.

    python scripts/build_and_sim.py [--config diagrams/sim.yaml] [--out outputs]
"""

from sepn_drake.demo import main

if __name__ == "__main__":
    main()
