#!/usr/bin/env python
"""The learned-policy ablation table: methods (one actor per training seed) and controllers on
the evaluation script's episodes, mean ± std over training seeds.

    python scripts/ablation.py --out results/ablation-n3 \
        --method nash=nash --method switching=switching \
        --method "DAgger (Nash)=runs/im-s0/actor.pt,runs/im-s1/actor.pt,runs/im-s2/actor.pt"

Writes DIR/ablation.md, DIR/ablation.json and DIR/learning_curves.png (the validation curves in
the actors' run folders). All logic lives in `gt_tracking_harness.ablation`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from gt_tracking_harness.ablation import evaluate_methods, learning_curves, parse_method, table_markdown, training_cost
    from gt_tracking_harness.cli import (OneLineParser, add_env_arguments, add_runner_arguments, env_config,
                                         env_overrides, positive_int, runner_from, study_interruptions)
    from gt_tracking_harness.episodes import check_policy_name, study_log
    from gt_tracking_harness.files import atomic_write, check_writable_folder
    from gt_tracking_env import EnvConfig

    ap = OneLineParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--method", action="append", default=[], metavar="LABEL=PATH[,PATH...]",
                    help="a row: its actor files (.pt), SB3 zips or a controller name (repeatable)")
    add_env_arguments(ap, EnvConfig(), skip=("init_noise",))
    ap.add_argument("--episodes", type=positive_int, default=10, help="seeded episodes (0..N-1) besides the canonical one")
    ap.add_argument("--out", type=Path, required=True, help="folder of the table, rows and curves")
    add_runner_arguments(ap, study=True)
    args = ap.parse_args(argv)
    try:
        if not args.method:
            raise ValueError("give at least one --method")
        methods = [parse_method(m) for m in args.method]
        env = env_config(EnvConfig(), env_overrides(vars(args)))
        for method in methods:
            for name in method.policies:
                check_policy_name(name, env)
                training_cost(name)
        check_writable_folder(args.out)
        log = study_log(args.out / "ablation.json", args.resume, args.overwrite)
        runner = runner_from(args, log)
    except (ValueError, OSError) as err:
        ap.error(str(err))
    with study_interruptions(ap.prog, log):
        rows = evaluate_methods(methods, env, tuple(range(args.episodes)), runner=runner)
    args.out.mkdir(parents=True, exist_ok=True)
    table = table_markdown(rows)
    header = (f"Evaluation: {env.scenario} scenario, N = {env.n_robots}, the canonical episode and seeds "
              f"0..{args.episodes - 1} (jitter 0.05 m); mean ± std over training seeds of each policy's mean "
              f"over the {rows[0]['episodes']} episodes.\n\n")
    atomic_write(args.out / "ablation.md", header + table)
    atomic_write(args.out / "ablation.json", json.dumps({"env": env.to_dict(), "rows": rows}, indent=2) + "\n")
    curves = learning_curves(methods, args.out / "learning_curves.png")
    print(header + table)
    print(f"wrote {args.out}/ablation.md, ablation.json" + (", learning_curves.png" if curves else
          " (no learning curves: no method's files have a run's evaluations.csv beside them)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
