#!/usr/bin/env python
"""Records training data from the station into HDF5 shards (see docs/data-format.md).

Its command line: sepn_drake.data.collection.main (`python scripts/collect_data.py --help`).
"""

import sys

from sepn_drake.data.collection import main

if __name__ == "__main__":
    sys.exit(main())
