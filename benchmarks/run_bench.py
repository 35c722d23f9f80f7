"""The benchmark of `mpsflow bench`, as a script: python benchmarks/run_bench.py [args...]."""

import sys

from mpsflow.cli import main

if __name__ == "__main__":
    sys.argv = ["mpsflow", "bench", *sys.argv[1:]]
    main()
