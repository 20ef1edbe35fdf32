#!/usr/bin/env python
"""`python scripts/train_mappo.py ...` from a clone = `gt-tracking-train-mappo ...` once installed; the code is in
gt_tracking_harness/commands/train_mappo.py."""

import sys

from gt_tracking_harness.commands.train_mappo import main

if __name__ == "__main__":
    sys.exit(main())
