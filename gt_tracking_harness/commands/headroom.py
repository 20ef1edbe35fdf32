#!/usr/bin/env python
"""The headroom study (docs/headroom.md): the rollout planner over switching against H on the
canonical paper episode, why a short lookahead loses, and the 11 evaluation episodes. All logic
lives in `gt_tracking_harness.headroom`; this file parses arguments and writes the files.

    python scripts/headroom.py sweep --out results/headroom --figure docs/headroom_curve.png \
        --mechanism-figure docs/headroom_mechanism.png
    python scripts/headroom.py evaluate --out results/headroom \
        --policies "switching,rollout(horizon=20,candidates=deviations,formation_weight=50)"
    python scripts/headroom.py spikes --out results/headroom \
        --policies actor:baselines/models/actor_n3.pt,switching --figure docs/learned_spike.png
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

STUDIES = ("sweep", "evaluate", "spikes")


def main(argv: list[str] | None = None) -> int:
    from gt_tracking_harness import headroom as hr
    from gt_tracking_harness.cli import (OneLineParser, add_env_arguments, add_runner_arguments, env_config,
                                         env_overrides, runner_from, seed_list, study_interruptions)
    from gt_tracking_harness.episodes import check_policy_name, split_policy_names, study_log
    from gt_tracking_harness.files import atomic_write, check_writable_folder
    from gt_tracking_env import EnvConfig

    ap = OneLineParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("study", choices=STUDIES, help="which study to run (see the module docstring)")
    ap.add_argument("--out", type=Path, default=Path("results/headroom"), help="folder of the study's files "
                                                                              "(default: results/headroom)")
    ap.add_argument("--horizons", type=seed_list, default=(1, 2, 5, 10, 20, 50, 100),
                    help="sweep: the planner's horizons H (default: 1,2,5,10,20,50,100)")
    ap.add_argument("--weights", default="0,50", help="sweep: formation weights w_f, comma-separated (default: 0,50)")
    ap.add_argument("--candidates", default="deviations", help="sweep: the planner's candidates (default: deviations)")
    add_env_arguments(ap, EnvConfig(), skip=("init_noise",))
    ap.add_argument("--policies", default="switching,rollout(horizon=20,candidates=deviations,formation_weight=50)",
                    help="evaluate: policy names, comma-separated (default: switching and the planner at H = 20, "
                         "w_f = 50); spikes: the policy, then the reference it is compared with")
    ap.add_argument("--seeds", type=seed_list, default=tuple(range(10)), help="evaluate, spikes: jittered episodes' "
                                                                              "seeds (default: 0..9)")
    ap.add_argument("--canonical-only", action="store_true", help="evaluate, spikes: the canonical episode only (no seeds)")
    ap.add_argument("--no-canonical", action="store_true",
                    help="evaluate: the seeded episodes only, e.g. the trainers' validation episodes (--scenario random "
                         "--max-cycles 3000 --seeds 500000,500001,...)")
    ap.add_argument("--figure", type=Path, help="sweep: plot I_MAX against H here; spikes: the largest spike (PNG)")
    ap.add_argument("--mechanism-figure", type=Path, help="sweep: plot the robots' distances to the target here (PNG)")
    add_runner_arguments(ap, study=True)
    args = ap.parse_args(argv)
    try:
        weights = [float(w) for w in args.weights.split(",") if w.strip()]
    except ValueError:
        ap.error(f"--weights must be comma-separated numbers, got {args.weights!r}")
    policies = split_policy_names(args.policies)
    if args.no_canonical and (args.study != "evaluate" or args.canonical_only or not args.seeds):
        ap.error("--no-canonical is for evaluate, with --seeds and without --canonical-only")
    if args.study == "spikes" and len(policies) != 2:
        ap.error(f"spikes compares two policies (the policy, then its reference), got --policies {args.policies!r}")
    try:
        env = env_config(EnvConfig(), env_overrides(vars(args)))
        for name in policies if args.study != "sweep" else [hr.planner(1, w, args.candidates) for w in weights]:
            check_policy_name(name, env)
        check_writable_folder(args.out)
    except ValueError as err:
        ap.error(str(err))
    label = "" if env.scenario == "paper" and env.n_robots == 3 else f"-{env.scenario}-n{env.n_robots}"
    label += "-canonical" if args.study != "sweep" and args.canonical_only else ""
    label += "-seeded" if args.no_canonical else ""
    if args.study == "sweep" and env.replace(max_cycles=EnvConfig().max_cycles) != EnvConfig():
        ap.error("sweep runs the canonical paper episode: of the env keys only --max-cycles applies")
    target = args.out / f"{args.study}{label}.json"
    try:
        log = study_log(target, args.resume, args.overwrite)
        runner = runner_from(args, log)
    except ValueError as err:
        ap.error(str(err))
    args.out.mkdir(parents=True, exist_ok=True)
    with study_interruptions(ap.prog, log):
        rows = run_study(args, env, weights, policies, runner)
    atomic_write(target, json.dumps({"rows": rows} if isinstance(rows, list) else rows, indent=2) + "\n")
    print(f"wrote {target}")
    return 0


def run_study(args, env, weights: list[float], policies: tuple[str, ...], runner) -> list | dict:
    """The study's rows (the sweep with --mechanism-figure: also the robots' cost terms), its
    tables printed and figures written."""
    import numpy as np

    from gt_tracking_harness import headroom as hr
    from gt_tracking_harness.summaries import markdown_table as markdown
    from gt_tracking_env import EnvConfig

    if args.study == "sweep":
        rows, traces = hr.sweep(args.horizons, weights, runner, env.max_cycles, args.candidates)
        columns = ["policy", "horizon", "formation_weight", *hr.METRICS]
        print(markdown(rows, columns))
        base = rows[0]["i_max_mean"]
        if args.figure:
            print(f"wrote {hr.curve_figure(rows, base, args.figure)}")
        if args.mechanism_figure:
            from gt_tracking_env import Params

            h = 20 if 20 in args.horizons else max(args.horizons)
            names = ["switching"] + [hr.planner(h, w, args.candidates) for w in weights]
            labels = ["switching"] + [f"rollout H={h}, w_f={w:g}" for w in weights]
            radius = hr.best_radius(Params())
            slot = float(np.linalg.norm(EnvConfig().formation_offsets, axis=1).mean())
            print(f"wrote {hr.mechanism_figure(traces, names, labels, radius, slot, Params().dt, args.mechanism_figure)}")
            terms = []
            for name in names:
                d = hr.distances_to_target(traces[name])
                print(f"{name}: mean distance to the target per robot {d.mean(axis=0).round(3).tolist()} m")
                for span, window in hr.SPANS.items():
                    if not range(len(d))[window]:
                        continue  # an episode shorter than the span (--max-cycles)
                    terms.append({"policy": name, "span": span, **hr.max_robot_terms(traces[name], Params(), window)})
            print(markdown(terms, list(terms[0])))
            rows = {"sweep": rows, "max_robot_terms": terms}
    elif args.study == "spikes":
        seeds = () if args.canonical_only else args.seeds
        rows, figure = hr.spikes(policies[0], policies[1], runner, seeds, env=env)
        print(markdown(rows["episodes"], list(rows["episodes"][0])))
        if rows["runs"]:
            print(markdown(rows["runs"], list(rows["runs"][0])))
        print(f"spike steps (I_MAX above {1 + hr.SPIKE_EXCESS:g} x the reference's): {rows['spike_share']:.1%}; "
              f"the reverse: {rows['reverse_share']:.1%}")
        for key, share in rows["where"].items():
            print(f"  {key}: {share['spike_steps_share']:.0%} of spike steps, {share['all_steps_share']:.0%} of all steps")
        for side, terms in rows.get("terms_at_spikes", {}).items():
            print(f"  {side} at the spike steps, highest-cost robot: " + ", ".join(f"{k} {v:.2f}" for k, v in terms.items()))
        print("  canonical episode by span: " + ", ".join(f"{k} {v:.1%}" for k, v in rows["canonical_spans"].items()))
        if args.figure and figure:
            print(f"wrote {hr.spike_figure(figure, policies, env.params, args.figure)}")
    else:
        seeds = () if args.canonical_only else args.seeds
        rows, wall = hr.evaluate(policies, runner, seeds, env=env, canonical=not args.no_canonical)
        columns = ["policy", "episodes", *(c for m in hr.METRICS for c in (m, f"{m}_ci95"))]
        print(markdown(rows, columns))
        for row in rows:  # the paper scenario: which cost term, on which part of the route
            for span, terms in row.get("terms_by_span", {}).items():
                print(f"  {row['policy']}, {span}: I_MAX {terms['i_max_mean']:.2f}; highest-cost robot: "
                      + ", ".join(f"{k} {v:.2f}" for k, v in terms.items() if k != "i_max_mean"))
        where = f"Ray at {runner.ray_address}" if runner.ray_address else f"{runner.workers} workers"
        print(f"{len(policies)} policies x {rows[0]['episodes']} episodes on {where}: {wall:.0f} s")
    return rows


if __name__ == "__main__":
    sys.exit(main())
