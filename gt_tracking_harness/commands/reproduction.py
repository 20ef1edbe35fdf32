#!/usr/bin/env python
"""The reproduction study (see docs/reproduction.md): the switching-threshold sweep, why
switching ≈ Nash here, and the alternative readings of the paper's gaps, on the paper
scenario with the same seeded episodes for every variant. All logic lives in
`gt_tracking_harness.reproduction`; this file parses arguments and writes the files.

    python scripts/reproduction.py sweep --out results/reproduction      # Ith sweep, Pareto curve
    python scripts/reproduction.py separability --out results/reproduction
    python scripts/reproduction.py readings --out results/reproduction
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

#: Ith values of the sweep: always-Stackelberg (below every I_MAX) ... always-Nash (above).
THRESHOLDS = (-1e9, 7.0, 7.5, 7.8, 7.96, 8.1, 8.3, 8.5, 8.8, 9.2, 9.6, 10.0, 10.5, 11.0, 12.0, 1e9)


def main(argv: list[str] | None = None) -> int:
    from gt_tracking_harness.cli import (OneLineParser, add_env_arguments, add_runner_arguments, env_config,
                                         env_overrides, positive_int, runner_from, study_interruptions)
    from gt_tracking_harness.episodes import study_log
    from gt_tracking_harness.files import atomic_write, check_writable_folder
    from gt_tracking_env import EnvConfig

    ap = OneLineParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("study", choices=["sweep", "separability", "readings"], help="which study to run (see the module docstring)")
    ap.add_argument("--out", type=Path, default=Path("results/reproduction"), help="folder of the study's files")
    ap.add_argument("--episodes", type=positive_int, default=20, help="seeded episodes per variant (seeds 0..K-1)")
    ap.add_argument("--init-noise", type=float, default=0.05, help="start jitter of the seeded episodes [m]")
    add_env_arguments(ap, EnvConfig(), skip=("init_noise",))
    add_runner_arguments(ap, study=True)
    args = ap.parse_args(argv)
    try:
        env = env_config(EnvConfig(), env_overrides(vars(args)))
        check_writable_folder(args.out)
        if not 0 <= args.init_noise <= 1:
            raise ValueError(f"--init-noise must be in [0, 1] m, got {args.init_noise}")
        log = study_log(args.out / f"{args.study}.json", args.resume, args.overwrite)
        runner = runner_from(args, log)
    except (ValueError, OSError) as err:
        ap.error(str(err))
    out = args.out
    with study_interruptions(ap.prog, log):
        result, rows = run_study(args, env, runner)
    atomic_write(out / f"{args.study}.json", json.dumps(result, indent=2, default=_json) + "\n")
    if rows:
        import csv
        import io

        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
        atomic_write(out / f"{args.study}_episodes.csv", buf.getvalue())
    print(f"wrote {out}/{args.study}.json and its figures/tables")
    return 0


def run_study(args, env, runner) -> tuple[dict, list[dict]]:
    """The study's result (its JSON) and per-episode rows; its figures and tables written."""
    from gt_tracking_harness import reproduction as rp
    from gt_tracking_harness.execution import run_tasks
    from gt_tracking_harness.files import atomic_write

    seeds = tuple(range(args.episodes))
    meta = {"env": env.to_dict(), "seeds": list(seeds), "init_noise": args.init_noise}
    out = args.out
    if args.study == "sweep":
        rows, summary = rp.sweep(THRESHOLDS, seeds, args.init_noise, env, runner)
        crossing = {key: rp.threshold_for_share(summary, key) for key in ("comm_ratio", "comm_strict")}
        result = {**meta, "thresholds": list(THRESHOLDS), "summary": summary, "Ith_for_paper_share": crossing}
        _plot_sweep(summary, out / "sweep_pareto.png")
        print(f"Ith giving the paper's {rp.PAPER_SHARE:.1%}: default reading {crossing['comm_ratio']}, "
              f"strict reading {crossing['comm_strict']}")
    elif args.study == "separability":
        per_seed: dict = {}
        run_tasks(rp.separability, [((k, args.init_noise if k else 0.0, env), k) for k in (0, 1, 2)],
                  per_seed.__setitem__, runner, lambda k: ("switching and nash", [k]))
        per_seed = dict(sorted(per_seed.items()))
        table = {k: {"dominant_share": float(t["dominant"].mean() / env.n_robots),
                     "nash_stackelberg_differ_share": float(t["differ"].mean()),
                     "mean_pure_equilibria": float(t["equilibria"].mean()),
                     "steps_with_one_equilibrium_share": float((t["equilibria"] == 1).mean()),
                     "stackelberg_share": float(t["stackelberg"].mean()),
                     "first_step_gap_over_1mm": int(next((i for i, g in enumerate(t["trajectory_gap"]) if g > 1e-3), -1)),
                     "mean_trajectory_gap_m": float(t["trajectory_gap"].mean())} for k, t in per_seed.items()}
        result = {**meta, "episodes": {("canonical" if k == 0 else f"seed-{k}"): v for k, v in table.items()}}
        rows = []
        _plot_separability(per_seed[0], env.params.dt, out / "separability.png")
    else:
        rows = rp.readings(seeds, args.init_noise, env, runner)
        result = {**meta, "table": rp.readings_table(rows)}
        atomic_write(out / "readings.md", _readings_markdown(result["table"]))
    return result, rows


def _json(x):
    return None if isinstance(x, float) and not math.isfinite(x) else str(x)


def _plot_sweep(summary, path):
    import matplotlib.pyplot as plt

    from gt_tracking_harness import reproduction as rp
    from gt_tracking_harness.figures import save_figure

    sw = sorted((e for e in summary if e["policy"] == "switching"), key=lambda e: e["Ith"])
    nash = next(e for e in summary if e["policy"] == "nash")
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4))
    for ax, key, label in ((axes[0], "i_max_mean", "I_MAX mean"), (axes[1], "formation_error_mean", "formation error [m]")):
        for comm, colour, name in (("comm_ratio", "tab:blue", "default reading"), ("comm_strict", "tab:orange", "strict reading")):
            ax.errorbar([e[comm] for e in sw], [e[key] for e in sw], xerr=[e[f"{comm}_ci95"] for e in sw],
                        yerr=[e[f"{key}_ci95"] for e in sw], fmt="o-", ms=3, lw=1, color=colour, label=f"switching, {name}")
            for e in sw:
                if e["Ith"] in (7.96, 9.2, 12.0):
                    ax.annotate(f"Ith={e['Ith']:g}", (e[comm], e[key]), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.errorbar([0.0], [nash[key]], yerr=[nash[f"{key}_ci95"]], fmt="s", color="k", label="Nash (no messages)")
        ax.axvline(rp.PAPER_SHARE, color="tab:red", ls="--", lw=1, label=f"paper: {rp.PAPER_SHARE:.1%}")
        ax.set_xlabel("communication / always-Stackelberg's (1 = always Stackelberg)")
        ax.set_ylabel(f"{label} (mean, 95 % CI)")
        ax.legend(fontsize=7)
    fig.suptitle("Switching threshold sweep, paper scenario (Ith = -1e9: always Stackelberg; 1e9: always Nash)")
    fig.tight_layout()
    return save_figure(fig, path)


def _plot_separability(t, dt, path):
    import matplotlib.pyplot as plt
    import numpy as np

    from gt_tracking_harness.figures import save_figure

    time = np.arange(1, len(t["dominant"]) + 1) * dt
    window = max(1, min(50, len(time)))  # "same" convolution keeps the length only while window <= len

    def smooth(x):  # running mean, normalised at the ends (no drop from zero padding)
        kernel = np.ones(window)
        return np.convolve(np.asarray(x, float), kernel, mode="same") / np.convolve(np.ones(len(x)), kernel, mode="same")

    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    axes[0].plot(time, smooth(t["dominant"]), lw=0.8)
    axes[0].set_ylabel("robots with a\ndominant action")
    axes[1].plot(time, smooth(t["differ"]), lw=0.8, label="Nash ≠ Stackelberg profile")
    axes[1].plot(time, smooth(t["stackelberg"]), lw=0.8, label="switching in Stackelberg mode")
    axes[1].set_ylabel(f"share ({window}-step mean)")
    axes[1].legend(fontsize=7)
    axes[2].plot(time, t["equilibria"], lw=0.6)
    axes[2].set_ylabel("pure equilibria")
    axes[3].semilogy(time[: len(t["trajectory_gap"])], np.maximum(t["trajectory_gap"], 1e-12), lw=0.8)
    axes[3].set_ylabel("Nash vs switching\nmean robot gap [m]")
    axes[3].set_xlabel("time [s]")
    fig.suptitle("Why switching ≈ Nash: the canonical paper episode (switching controller's states)")
    fig.tight_layout()
    return save_figure(fig, path)


def _readings_markdown(table):
    cols = [k for k in table[0] if k not in ("reading", "what", "episodes")]
    lines = ["| reading | episodes | " + " | ".join(cols) + " |", "|" + "---|" * (len(cols) + 2)]
    for e in table:
        cells = [f"{e[c][0]:.3f} ± {e[c][1]:.3f}" for c in cols]
        lines.append(f"| {e['reading']} | {e['episodes']} | " + " | ".join(cells) + " |")
    lines += ["", *[f"- `{e['reading']}`: {e['what']}" for e in table]]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
