#!/usr/bin/env python
"""Benchmark: env throughput beside peers, decision latency vs N, closed-loop episode time,
PPO training throughput, the batched engine beside VMAS, and peak memory. Prints Markdown
tables; `--out` writes JSON.

    python scripts/benchmark.py --out results/benchmark.json --figure docs/decision_latency.png \
        --search-figure docs/search_latency.png
    python scripts/benchmark.py --quick            # tiny budget (smoke test)
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

SECTIONS = ("env", "decisions", "large_teams", "episodes", "ppo", "batched", "batched_decisions", "batched_scaling",
            "snapshots", "render", "torchrl", "rllib", "cold_start")


def table(rows: list[dict], title: str) -> str:
    if not rows:
        return f"## {title}\n\n(skipped: dependency not installed)\n"
    cols = list(dict.fromkeys(k for r in rows for k in r))

    def fmt(v):
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.3g}" if abs(v) < 1000 else f"{v:,.0f}"
        return str(v)

    lines = [f"## {title}", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(c)) for c in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    from gt_tracking_harness import benchmark as bm
    from gt_tracking_harness.cli import OneLineParser

    ap = OneLineParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny budget, for a smoke test")
    ap.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated subset of {SECTIONS}")
    ap.add_argument("--out", type=Path, help="write the figures as JSON here")
    ap.add_argument("--figure", type=Path, help="plot decision latency against N here (PNG)")
    ap.add_argument("--search-figure", type=Path, help="plot the large-team search latency against N here (PNG)")
    ap.add_argument("--batched-figure", type=Path, help="plot world-steps/s against B here (PNG; needs the batched "
                                                        "and batched_scaling sections)")
    args = ap.parse_args(argv)
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown:
        ap.exit(2, f"{ap.prog}: error: unknown sections {unknown}; expected some of {list(SECTIONS)}\n")
    budget = bm.Budget.quick() if args.quick else bm.Budget()
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    meta = {"date": time.strftime("%Y-%m-%d"), "cpu": cpu, "cores": os.cpu_count(),
            "python": platform.python_version(), "budget": budget.__dict__}
    print(f"# Benchmark {meta['date']} — {cpu}, {meta['cores']} cores, Python {meta['python']}\n")
    results: dict = {"meta": meta}
    steps = {
        "env": ("Raw env.step throughput (random actions)", bm.env_throughput),
        "decisions": ("Decision latency, game_state() to joint action", bm.decision_latency),
        "large_teams": ("Large teams: best-response decision latency against N", bm.search_latency),
        "episodes": ("Closed-loop paper-scenario episode per policy", bm.episode_times),
        "ppo": ("PPO training throughput (n_steps 128, one torch thread)", bm.ppo_throughput),
        "batched": ("Batched engines: ours, VMAS and JaxMARL, world-steps/s (one core, then every core)",
                    bm.batched_throughput),
        "batched_decisions": ("Batched controllers: per-world decision time [µs], compiled vs per-world Python",
                              bm.batched_decisions),
        "batched_scaling": ("Our batched engine against B and N", bm.batched_scaling),
        "snapshots": ("World snapshots: snapshot() + restore() against deepcopy, N = 3 [µs]", bm.snapshots),
        "render": ("Rendering, rgb_array frames/s", bm.render_throughput),
        "torchrl": ("TorchRL rollouts: native batched env, PettingZooWrapper, VMAS, world-steps/s", bm.torchrl_throughput),
        "rllib": ("RLlib PPO sampling against worlds per env runner, env-steps/s", bm.rllib_throughput),
        "cold_start": ("First use in a new process with an empty numba cache [s]", bm.cold_start),
    }
    for key in sections:
        title, fn = steps[key]
        rows = fn(budget)
        results[key] = rows
        print(table(rows, title), flush=True)
    results["missing_peers"] = dict(bm.MISSING)
    for peer, how in bm.MISSING.items():
        print(f"missing peer: {peer} is not installed, its rows are absent ({how})")
    if args.figure and results.get("decisions"):
        print(f"wrote {bm.latency_figure(results['decisions'], args.figure)}")
    if args.batched_figure and results.get("batched_scaling"):
        print(f"wrote {bm.batched_figure(results.get('batched', []), results['batched_scaling'], args.batched_figure)}")
    if args.search_figure and results.get("large_teams"):
        print(f"wrote {bm.search_figure(results['large_teams'], args.search_figure)}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=2))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
