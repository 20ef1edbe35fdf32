#!/usr/bin/env python
"""`python scripts/train_ppo.py ...` from a clone = `gt-tracking-train-ppo ...` once installed; the code is in
gt_tracking_harness/commands/train_ppo.py."""

import sys

from gt_tracking_harness.commands.train_ppo import main

if __name__ == "__main__":
    sys.exit(main())
