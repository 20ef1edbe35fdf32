"""The whole evaluation of policies on one env config: run every episode (resuming a result
set), write metrics.csv, summary.md, summary.json, the figures and optional GIFs.

The evaluation script (`scripts/evaluate_baselines.py`) is a thin front end to `run_evaluation`;
the parts live beside it: `episodes` (running), `metrics` (the metric record), `summaries`,
`files`, `figures`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gt_tracking_env import EnvConfig

from .episodes import CANONICAL, EpisodeResult, EpisodeSpec, episode_specs, run_episode, run_many
from .files import atomic_write, load_traces, read_metrics_csv, save_traces, trace_file, write_metrics_csv
from .metrics import LOST_DISTANCE
from .summaries import paper_claims, summarise, summary_json, summary_markdown


@dataclass(frozen=True)
class EvaluationConfig:
    """Everything `run_evaluation` needs (the script's arguments). `env` configures every
    episode; its `init_noise` is replaced by 0 (canonical episode) and `init_noise` (seeded)."""

    out: Path
    policies: tuple[str, ...] = ("nash", "stackelberg", "switching", "team_optimum", "straight", "random")
    env: EnvConfig = field(default_factory=EnvConfig)
    seeds: tuple[int, ...] = tuple(range(10))
    init_noise: float = 0.05
    canonical: bool = True
    workers: int = 2
    figures: bool = True
    gif: bool = False
    resume: bool = False
    progress: bool = True


def run_evaluation(cfg: EvaluationConfig) -> dict[str, Any]:
    """Run every episode (skipping those in an existing metrics.csv with `resume`), then write
    metrics.csv, summary.md, summary.json, the figures and optionally GIFs into `cfg.out`.

    Returns the summary (mean ± std per policy and metric) and the paper-claims rows.
    """
    from tqdm import tqdm

    out = Path(cfg.out)
    (out / "traces").mkdir(parents=True, exist_ok=True)
    metrics_path = out / "metrics.csv"
    done: list[dict[str, Any]] = read_metrics_csv(metrics_path) if cfg.resume and metrics_path.exists() else []
    finished = {(r["policy"], r["episode"]) for r in done}
    specs = episode_specs(cfg.policies, cfg.seeds, cfg.init_noise, cfg.canonical, cfg.env)
    todo = [s for s in specs if (s.policy, s.episode) not in finished]
    rows = {(r["policy"], r["episode"]): r for r in done}
    bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc="episodes", disable=not cfg.progress)

    def on_done(spec: EpisodeSpec, result: EpisodeResult) -> None:
        rows[(spec.policy, spec.episode)] = result.metrics
        if result.traces:
            save_traces(trace_file(out, spec.policy), result.traces)
        # rewrite after every episode: an interrupted run keeps what it finished
        write_metrics_csv(metrics_path, [rows[k] for k in _ordered(specs, rows)])
        bar.update(1)

    run_many(todo, workers=cfg.workers, on_done=on_done)
    bar.close()
    ordered = [rows[k] for k in _ordered(specs, rows)]
    write_metrics_csv(metrics_path, ordered)
    summary = summarise(ordered)
    claims = paper_claims(summary)
    config = {k: (str(v) if isinstance(v, Path) else v.to_dict() if isinstance(v, EnvConfig) else v)
              for k, v in cfg.__dict__.items()}
    header = (
        f"# Baseline evaluation: {cfg.env.scenario} scenario, N = {cfg.env.n_robots}\n\n"
        f"Mean ± std over {len(cfg.seeds) + int(cfg.canonical)} episodes per policy "
        f"(canonical noise-free episode{'' if cfg.canonical else ' not'} included; seeds "
        f"{list(cfg.seeds)} with init_noise = {cfg.init_noise} m). I_MAX is the team's maximum "
        f"realised cost per step; 'target lost' means a robot farther than {LOST_DISTANCE} m "
        f"from the target."
    )
    atomic_write(out / "summary.md", summary_markdown(summary, claims, header))
    atomic_write(out / "summary.json", summary_json(summary, claims, config))

    if cfg.figures or cfg.gif:
        from . import figures

        traces = {p: load_traces(trace_file(out, p)) for p in cfg.policies if trace_file(out, p).exists()}
        params = cfg.env.params
        if cfg.figures and traces:
            figures.trajectories(traces, out / "trajectories.png", params.obstacle_radius)
            figures.max_cost(traces, params.Ith, params.dt, out / "max_cost.png")
            if "switching" in traces:
                figures.switching_mode(traces["switching"], params.dt, out / "switching_mode.png")
        if cfg.figures:
            figures.communication(summary, out / "communication.png")
        if cfg.gif:
            for name in cfg.policies:
                spec = EpisodeSpec(name, CANONICAL, 0, 0.0, cfg.env)
                frames = run_episode(spec, frame_every=max(1, cfg.env.max_cycles // 150)).traces["frames"]
                figures.write_gif(frames, out / f"episode_{trace_file(out, name).stem}.gif")
    return {"summary": summary, "claims": claims}


def _ordered(specs: Sequence[EpisodeSpec], rows: dict) -> list[tuple[str, str]]:
    return [(s.policy, s.episode) for s in specs if (s.policy, s.episode) in rows]
