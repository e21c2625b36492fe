#!/usr/bin/env python
"""Records training data from the station into HDF5 shards (see docs/data-format.md).

    python scripts/collect_data.py --config diagrams/sim.yaml --out data/sim --frames 200000 \\
        --workers 2
    python scripts/collect_data.py --out data/sim --verify

Rerunning the same command resumes: finished shards are kept, unfinished ones redone.
``--shard i/n`` (or RANK / WORLD_SIZE under torchrun) records every n-th shard from i, so
several processes or machines can share one collection.
"""

import sys

from sepn_drake.data.collection import main

if __name__ == "__main__":
    sys.exit(main())
