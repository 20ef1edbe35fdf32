#!/usr/bin/env python
"""`python scripts/train_imitation.py ...` from a clone = `gt-tracking-train-imitation ...` once installed; the code is in
gt_tracking_harness/commands/train_imitation.py."""

import sys

from gt_tracking_harness.commands.train_imitation import main

if __name__ == "__main__":
    sys.exit(main())
