#!/usr/bin/env python
"""`python scripts/headroom.py ...` from a clone = `gt-tracking-headroom ...` once installed; the code is in
gt_tracking_harness/commands/headroom.py."""

import sys

from gt_tracking_harness.commands.headroom import main

if __name__ == "__main__":
    sys.exit(main())
