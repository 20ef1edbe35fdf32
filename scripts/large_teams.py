#!/usr/bin/env python
"""`python scripts/large_teams.py ...` from a clone = `gt-tracking-large-teams ...` once installed; the code is in
gt_tracking_harness/commands/large_teams.py."""

import sys

from gt_tracking_harness.commands.large_teams import main

if __name__ == "__main__":
    sys.exit(main())
