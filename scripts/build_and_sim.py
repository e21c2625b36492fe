#!/usr/bin/env python
"""The main job: the Baxter station and a pose-space servo closing the loop on task 0.

    python scripts/build_and_sim.py [--model M] [--method gn|backprop|mpc] [--task 0]
                                    [--config diagrams/sim.yaml] [--out outputs]
    python scripts/build_and_sim.py --station-only   # scripted motion, frames and flow
"""

from sepn_drake.experiments.demo import main

if __name__ == "__main__":
    main()
