#!/usr/bin/env python
"""The prediction table and pose-space diagnostics for trained checkpoints.

    python scripts/evaluate.py --checkpoints runs/sepn/best.pt ... --data data/sim \
        [--noisy-data data/noisy] [--config diagrams/sim.yaml] --out outputs/eval

Without ``--data`` only the pose resolution near the goals of ``--resolution-tasks`` (a
development task set, never diagrams/tasks.yaml) is measured; ``--resolution-tasks ''``
skips it.
"""

from sepn_drake.control.evaluate import main

if __name__ == "__main__":
    main()
