"""The harness around the env and the controllers: evaluation episodes, metrics, summaries and
their files, figures, training helpers and the SB3 vector env, the benchmark, and the command
line types the scripts share. Imports run one way: the commands (`gt_tracking_harness.commands`,
the installed `gt-tracking-*` entry points) → the harness → baselines → gt_tracking_env.

`score_policy` scores a policy of one's own against the baselines on the evaluation's episodes;
a `Runner` says where the episodes run (`Runner(workers=2)`, `Runner(ray_address="auto")`).
"""

from .execution import Runner
from .scoring import Scores, score_policy

__all__ = ["Runner", "Scores", "score_policy"]
