"""The harness around the env and the controllers: evaluation episodes, metrics, summaries and
their files, figures, training helpers and the SB3 vector env, the benchmark, and the command
line types the scripts share. Imports run one way: scripts → experiments → baselines →
gt_tracking_env.
"""
