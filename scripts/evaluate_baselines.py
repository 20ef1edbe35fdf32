#!/usr/bin/env python
"""`python scripts/evaluate_baselines.py ...` from a clone = `gt-tracking-evaluate ...` once installed; the code is in
gt_tracking_harness/commands/evaluate_baselines.py."""

import sys

from gt_tracking_harness.commands.evaluate_baselines import main

if __name__ == "__main__":
    sys.exit(main())
