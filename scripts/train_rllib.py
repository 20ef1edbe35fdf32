#!/usr/bin/env python
"""`python scripts/train_rllib.py ...` from a clone = `gt-tracking-train-rllib ...` once installed; the code is in
gt_tracking_harness/commands/train_rllib.py."""

import sys

from gt_tracking_harness.commands.train_rllib import main

if __name__ == "__main__":
    sys.exit(main())
