#!/usr/bin/env python
"""Paper-scale timings on a GPU (one prepared run, a few minutes at most):

    python scripts/gpu_benchmark.py --json gpu.json          # CUDA
    python scripts/gpu_benchmark.py --device cpu --steps 2   # try it on the CPU
"""

from sepn_drake.benchmarks.device import main

if __name__ == "__main__":
    main()
