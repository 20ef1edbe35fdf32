#!/usr/bin/env python
"""`python scripts/ensemble_actors.py ...` from a clone = `gt-tracking-ensemble-actors ...` once installed; the code is in
gt_tracking_harness/commands/ensemble_actors.py."""

import sys

from gt_tracking_harness.commands.ensemble_actors import main

if __name__ == "__main__":
    sys.exit(main())
