#!/usr/bin/env python
"""`python scripts/ablation.py ...` from a clone = `gt-tracking-ablation ...` once installed; the code is in
gt_tracking_harness/commands/ablation.py."""

import sys

from gt_tracking_harness.commands.ablation import main

if __name__ == "__main__":
    sys.exit(main())
