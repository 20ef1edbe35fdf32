#!/usr/bin/env python
"""The large-team study (docs/large_teams.md): best-response search against the exhaustive
rules, and the baselines at N = 3 … 64 on the random scenario. All logic lives in
`gt_tracking_harness.large_teams`; this file parses arguments and writes the files.

    python scripts/large_teams.py agreement --out results/large_teams   # states, N = 3, 5, 8
    python scripts/large_teams.py episodes --out results/large_teams    # whole episodes per method
    python scripts/large_teams.py scaling --out results/large_teams --figure docs/large_teams_scaling.png
    python scripts/large_teams.py scaling --task large_team --batched --out results/large_teams_scaled
    python scripts/large_teams.py factors --episodes 10 --out results/large_teams  # one factor at a time
    python scripts/large_teams.py breakup --sizes 16 --figure docs/large_teams_breakup.png  # one episode, per robot
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

STUDIES = ("agreement", "episodes", "scaling", "factors", "breakup")


def main(argv: list[str] | None = None) -> int:
    from gt_tracking_harness.summaries import markdown_table as markdown
    from gt_tracking_harness.cli import (OneLineParser, add_runner_arguments, positive_int, runner_from, seed_list,
                                         study_interruptions)
    from gt_tracking_harness.episodes import study_log
    from gt_tracking_harness.files import atomic_write, check_writable_folder
    from gt_tracking_env import MAX_ROBOTS
    from gt_tracking_env.tasks import TASKS

    ap = OneLineParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("study", choices=STUDIES, help="which study to run (see the module docstring)")
    ap.add_argument("--out", type=Path, default=Path("results/large_teams"), help="folder of the study's files")
    ap.add_argument("--sizes", type=seed_list, help="team sizes (default: 3,5,8 for agreement and episodes; "
                                                    "3,5,8,16,32,64 for scaling; 3,5,6,8,16,32 for factors)")
    ap.add_argument("--episodes", type=positive_int, default=6, help="seeded episodes per row (seeds 0..K-1)")
    ap.add_argument("--max-cycles", type=positive_int, default=3000, help="steps per episode")
    ap.add_argument("--policies", default="nash,switching,team_optimum", help="policy names, comma-separated")
    ap.add_argument("--ppo", type=Path, help="a saved PPO model evaluated beside the baselines at its own N")
    ap.add_argument("--figure", type=Path, help="scaling: plot the table against N here; breakup: the first "
                                                "size's episode on both tasks (PNG)")
    ap.add_argument("--seed", type=int, default=0, help="breakup: the episode's seed")
    ap.add_argument("--task", choices=TASKS, default="paper",
                    help="scaling: the env's task (large_team: the rules of gt_tracking_env.tasks)")
    ap.add_argument("--observe-robots", type=positive_int, default=None,
                    help="scaling: observations hold the k nearest other robots (for a learned policy made for any N, "
                         "e.g. train_imitation.py --team-sizes); the controllers read the game state either way")
    ap.add_argument("--batched", action="store_true",
                    help="scaling: each policy's seeds as the worlds of one batched engine (same rows, faster)")
    add_runner_arguments(ap, study=True)
    args = ap.parse_args(argv)
    policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    seeds = list(range(args.episodes))
    try:
        check_writable_folder(args.out)
        if args.ppo is not None and not args.ppo.is_file():
            raise ValueError(f"--ppo {str(args.ppo)!r} is not a file")
    except (ValueError, OSError) as err:
        ap.error(str(err))
    default_sizes = {"scaling": (3, 5, 8, 16, 32, 64), "factors": (3, 5, 6, 8, 16, 32),
                     "breakup": (16,)}.get(args.study, (3, 5, 8))
    sizes = list(args.sizes or default_sizes)
    if not all(1 <= n <= MAX_ROBOTS for n in sizes):
        ap.error(f"--sizes must be team sizes in 1..{MAX_ROBOTS}, got {sizes}")
    if args.study in ("agreement", "episodes") and max(sizes) > 10:
        ap.error(f"--sizes for {args.study} must be at most 10 (the exhaustive rule's limit), got {sizes}")
    meta = {"sizes": sizes, "seeds": seeds, "max_cycles": args.max_cycles, "policies": policies, "task": args.task,
            "observe_robots": args.observe_robots}
    out = args.out
    try:  # after every other check: --overwrite empties the kept episodes
        log = study_log(args.out / f"{args.study}.json", args.resume, args.overwrite)
        runner = runner_from(args, log)
    except ValueError as err:
        ap.error(str(err))
    with study_interruptions(ap.prog, log):
        rows, columns = run_study(args, sizes, policies, seeds, runner)
    table = markdown(rows, columns)
    print(table)
    atomic_write(out / f"{args.study}.json", json.dumps({**meta, "rows": rows}, indent=1))
    atomic_write(out / f"{args.study}.md", table)
    print(f"wrote {out / args.study}.json and .md")
    return 0


def run_study(args, sizes: list[int], policies: list[str], seeds: list[int], runner) -> tuple[list, list[str]]:
    """The study's rows and the table's columns (files the study writes besides its table, too)."""
    from gt_tracking_harness import large_teams as lt
    from gt_tracking_harness.episodes import check_policy_name
    from gt_tracking_harness.execution import run_tasks
    from gt_tracking_harness.files import atomic_write
    from gt_tracking_env import EnvConfig

    def fits(name: str, n: int) -> bool:  # a learned policy applies where its observations fit
        try:
            check_policy_name(name, EnvConfig(scenario="random", n_robots=n))
            return True
        except ValueError:
            return False

    if args.study == "agreement":
        cases = [(n, scenario) for n in sizes for scenario in ("paper", "random")]
        found: dict = {}
        run_tasks(lt.agreement, [((n, scenario, seeds, args.max_cycles), k) for k, (n, scenario) in enumerate(cases)],
                  found.__setitem__, runner, lambda k: (f"switching at N = {cases[k][0]}, {cases[k][1]}", seeds))
        rows = [found[k] for k in range(len(cases))]
        columns = ["n_robots", "scenario", "states", "exhaustive_pure", "search_verified_where_pure_share",
                   "same_nash_share", "same_switching_share", "same_team_optimum_share",
                   "team_total_excess_mean", "team_total_excess_max"]
    elif args.study == "episodes":
        rows = [r for n in sizes for r in lt.method_pairs(n, "random", policies, seeds, args.max_cycles,
                                                          runner=runner)]
        columns = ["n_robots", "policy", "episodes", "identical_episodes", "i_max_mean_exhaustive", "i_max_mean_diff",
                   "i_max_mean_diff_ci95", "formation_error_mean_exhaustive", "formation_error_mean_diff",
                   "formation_error_mean_diff_ci95", "collisions_total_diff"]
    elif args.study == "breakup":
        from gt_tracking_env.tasks import TASKS

        cases = [(n, task) for n in sizes for task in TASKS]
        traces: dict = {}
        run_tasks(lt.breakup_trace, [((n, args.seed, args.max_cycles, policies[0], task), k)
                                     for k, (n, task) in enumerate(cases)],
                  traces.__setitem__, runner, lambda k: (f"{policies[0]} at N = {cases[k][0]}, {cases[k][1]}", [args.seed]))
        rows = [{"n_robots": n, "task": task, "policy": policies[0], "seed": args.seed, **lt.breakup_summary(traces[k])}
                for k, (n, task) in enumerate(cases)]
        columns = list(rows[0])
        if args.figure:
            first = {f"{task} task, N = {n}": traces[k] for k, (n, task) in enumerate(cases) if n == sizes[0]}
            print(f"wrote {lt.breakup_figure(first, args.figure)}")
    elif args.study == "factors":
        rows = lt.factors(sizes, seeds, args.max_cycles, policy=policies[0], runner=runner)
        atomic_write(args.out / "factors_by_n.md", lt.factor_pivot(rows))
        columns = ["n_robots", "factor", "episodes", *(c for k in lt.FACTOR_METRICS for c in (k, f"{k}_ci95"))]
    else:
        extra = {n: [f"ppo:{args.ppo}"] for n in sizes if args.ppo is not None and fits(f"ppo:{args.ppo}", n)}
        episodes, rows = lt.scaling(sizes, policies, seeds, args.max_cycles, runner=runner, extra=extra,
                                    task=args.task, batched=args.batched, observe_robots=args.observe_robots)
        atomic_write(args.out / "scaling_episodes.json", json.dumps(episodes, indent=1))
        columns = ["n_robots", "policy", "episodes", *(c for k in lt.SCALING_METRICS for c in (k, f"{k}_ci95")),
                   "decision_time_ms_median"]
        if args.figure:
            print(f"wrote {lt.scaling_figure(rows, args.figure)}")
    return rows, columns


if __name__ == "__main__":
    sys.exit(main())
