"""``python -m bench [names...] [--quick]`` from a source checkout: see ``bench/run.py``."""

import os
import sys

from bench.run import main

if __name__ == "__main__":
    sys.exit(main(prog=os.environ.get("STATION_BENCH_PROG", "python -m bench")))
