#!/usr/bin/env python
"""`python scripts/benchmark.py ...` from a clone = `gt-tracking-benchmark ...` once installed; the code is in
gt_tracking_harness/commands/benchmark.py."""

import sys

from gt_tracking_harness.commands.benchmark import main

if __name__ == "__main__":
    sys.exit(main())
