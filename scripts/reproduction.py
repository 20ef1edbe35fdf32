#!/usr/bin/env python
"""`python scripts/reproduction.py ...` from a clone = `gt-tracking-reproduction ...` once installed; the code is in
gt_tracking_harness/commands/reproduction.py."""

import sys

from gt_tracking_harness.commands.reproduction import main

if __name__ == "__main__":
    sys.exit(main())
