"""The harness around the env and the controllers: evaluation episodes, metrics, summaries and
their files, figures, training helpers and the SB3 vector env, the benchmark, and the command
line types the scripts share. Imports run one way: the commands (`gt_tracking_harness.commands`,
the installed `gt-tracking-*` entry points) → the harness → baselines → gt_tracking_env.

`score_policy` scores a policy of one's own against the baselines on the evaluation's episodes;
a `Runner` says where the episodes run (`Runner(workers=2)`, `Runner(ray_address="auto")`).
"""

import os as _os

from gt_tracking_env.first_use import MODE_VARIABLE as _FIRST_USE

# the harness runs long jobs (evaluations, training, in workers too): on a first use, compiling
# from the start beats running interpreted while a helper compiles (`gt_tracking_env.first_use`)
_os.environ.setdefault(_FIRST_USE, "compile")

from .execution import Runner  # noqa: E402
from .scoring import Scores, score_policy  # noqa: E402

__all__ = ["Runner", "Scores", "score_policy"]
