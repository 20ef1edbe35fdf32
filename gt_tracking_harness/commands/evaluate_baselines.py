#!/usr/bin/env python
"""Evaluate the baseline policies (and saved PPO models) on the paper scenario.

Writes DIR/metrics.csv (one row per policy x episode), DIR/summary.md, DIR/summary.json and
the figures (trajectories, I_MAX over time, switching mode, communication). All logic lives in
`gt_tracking_harness.evaluation`; this file only parses arguments.

    python scripts/evaluate_baselines.py --out results/paper
    python scripts/evaluate_baselines.py --policies nash,switching --episodes 3 --max-cycles 500
    gt-tracking-evaluate --policies nash,switching --policy my_policies:greedy --out results/mine
"""

from __future__ import annotations

import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from baselines.policies import POLICIES
    from gt_tracking_harness.cli import (OneLineParser, add_env_arguments, add_runner_arguments, env_config,
                                         env_overrides, interruptions_reported, positive_int, runner_from, seed_list)
    from gt_tracking_harness.episodes import check_policy_name, learned_libraries, split_policy_names
    from gt_tracking_harness.execution import start_workers, stop_started_workers
    from gt_tracking_harness.files import check_writable_folder, read_metrics_csv
    from gt_tracking_harness.evaluation import EvaluationConfig, ResultSetError, run_evaluation
    from gt_tracking_harness.summaries import console_summary

    defaults = EvaluationConfig(out=Path("results/paper"))
    ap = OneLineParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policies", default=",".join(defaults.policies),
                    help=f"comma-separated names ({', '.join(POLICIES)})")
    ap.add_argument("--ppo", action="append", default=[], metavar="PATH",
                    help="a saved SB3 PPO model (.zip) to evaluate beside the baselines (repeatable)")
    ap.add_argument("--actor", action="append", default=[], metavar="PATH",
                    help="an actor file (.pt) of scripts/train_imitation.py or scripts/train_mappo.py to evaluate "
                         "beside the baselines (repeatable)")
    ap.add_argument("--policy", action="append", default=[], metavar="MODULE:CALLABLE",
                    help="a policy of your own to evaluate beside the baselines (repeatable): a function "
                         "act(observations, env) -> {agent: action}, a policy object or its class, importable "
                         "from the working folder, e.g. my_policies:greedy")
    ap.add_argument("--rllib", action="append", default=[], metavar="CHECKPOINT",
                    help="a checkpoint of scripts/train_rllib.py to evaluate beside the baselines (repeatable; "
                         "needs ray[rllib])")
    add_env_arguments(ap, defaults.env, skip=("init_noise",))
    ap.add_argument("--episodes", type=positive_int, default=len(defaults.seeds),
                    help="seeded episodes with init_noise (seeds 0..N-1), besides the canonical one")
    ap.add_argument("--seeds", type=seed_list, help="explicit seeds, e.g. 0,1,2 (overrides --episodes)")
    ap.add_argument("--init-noise", type=float, default=defaults.init_noise, help="start jitter [m]")
    ap.add_argument("--no-canonical", action="store_true", help="skip the noise-free episode")
    add_runner_arguments(ap)
    ap.add_argument("--batched", action="store_true",
                    help="run each policy's seeded episodes as the worlds of one batched env (the same rows; "
                         "the batches spread over --workers processes or the Ray cluster)")
    ap.add_argument("--out", type=Path, default=defaults.out,
                    help="the result set's folder: metrics.csv, summary.md, summary.json, traces/, figures")
    ap.add_argument("--no-figures", action="store_true", help="write the tables only")
    ap.add_argument("--gif", action="store_true", help="also write an animation of one episode per policy")
    ap.add_argument("--mp4", action="store_true", help="also write a video of one episode per policy (video extra)")
    ap.add_argument("--resume", action="store_true",
                    help="add to the result set in --out: keep its rows, run only the episodes it lacks "
                         "(its env settings must be the same)")
    ap.add_argument("--overwrite", action="store_true", help="replace the result set --out holds")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)

    policies = split_policy_names(args.policies)
    policies += tuple(f"ppo:{path}" for path in args.ppo) + tuple(f"actor:{path}" for path in args.actor)
    policies += tuple(f"rllib:{path}" for path in args.rllib) + tuple(args.policy)
    try:
        if not policies:
            raise ValueError("--policies is empty")
        repeated = sorted({p for p in policies if policies.count(p) > 1})
        if repeated:
            raise ValueError(f"--policies/--ppo/--actor/--rllib/--policy name {repeated} more than once")
        if args.resume and args.overwrite:
            raise ValueError("--resume and --overwrite exclude each other")
        env = env_config(defaults.env, env_overrides(vars(args)))
        if not 0 <= args.init_noise <= 1:
            raise ValueError(f"--init-noise must be in [0, 1] m, got {args.init_noise}")
        check_writable_folder(args.out)
        if args.mp4:
            try:
                import imageio_ffmpeg  # noqa: F401
            except ImportError:
                raise ValueError("--mp4 needs the video extra: pip install -e '.[video]'") from None
        if args.ray_address is None and args.seeds != ():  # the workers start while the policies are checked
            start_workers(args.workers, preload=learned_libraries(policies))
        for name in policies:
            check_policy_name(name, env)
    except (ValueError, OSError) as err:
        stop_started_workers()
        ap.error(str(err))
    if args.seeds == ():
        ap.error("--seeds is empty")
    try:
        runner_from(args)  # joins the Ray cluster of --ray-address now: a wrong address fails before anything runs
    except ValueError as err:
        ap.error(str(err))
    seeds = args.seeds if args.seeds is not None else tuple(range(args.episodes))
    cfg = EvaluationConfig(
        out=args.out, policies=policies, env=env, seeds=seeds, init_noise=args.init_noise,
        canonical=not args.no_canonical, workers=args.workers, ray_address=args.ray_address, batched=args.batched,
        figures=not args.no_figures, gif=args.gif, mp4=args.mp4, resume=args.resume, overwrite=args.overwrite,
        progress=not args.quiet,
    )

    def kept() -> str:
        metrics = args.out / "metrics.csv"
        return f"{len(read_metrics_csv(metrics)) if metrics.exists() else 0} finished rows kept in {metrics}"

    try:
        with interruptions_reported(ap.prog, kept):
            result = run_evaluation(cfg)
    except ResultSetError as err:  # the result set in --out does not fit: nothing was run
        ap.error(str(err))
    print(console_summary(result))
    print(f"wrote {args.out}/metrics.csv, summary.md, summary.json" + ("" if args.no_figures else " and figures"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
