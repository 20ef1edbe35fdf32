"""The whole evaluation of policies on one env config: run every episode (resuming a result
set), write metrics.csv, summary.md, summary.json, the figures and optional GIFs.

The evaluation script (`scripts/evaluate_baselines.py`) is a thin front end to `run_evaluation`;
the parts live beside it: `episodes` (running), `metrics` (the metric record), `summaries`,
`files`, `figures`.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gt_tracking_env import EnvConfig
from gt_tracking_env.validation import first_line

from .episodes import CANONICAL, EpisodeResult, EpisodeSpec, episode_specs, run_batched, run_episode, run_many
from .execution import Runner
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
    ray_address: str | None = None
    batched: bool = False
    figures: bool = True
    gif: bool = False
    mp4: bool = False
    resume: bool = False
    overwrite: bool = False
    progress: bool = True


#: The file that records what a result set's rows were made with.
RESULT_SET = "result_set.json"


class ResultSetError(ValueError):
    """The folder holds a result set the evaluation must not mix with or replace."""


def result_set_config(cfg: EvaluationConfig) -> dict[str, Any]:
    """What every row of a result set shares: the env config and the seeded episodes' jitter.
    Policies, seeds and the canonical episode only add rows."""
    return {"env": cfg.env.to_dict(), "init_noise": cfg.init_noise}


def open_result_set(cfg: EvaluationConfig) -> list[dict[str, Any]]:
    """The finished rows `cfg.out` holds, checked against `cfg` (`ResultSetError` when the
    folder holds another result set or rows it cannot vouch for).

    With `resume`, the folder's rows are kept and added to (its config must be the same);
    with `overwrite`, the folder's result set is replaced; with neither, a folder that holds
    rows is refused, so nothing finished is lost."""
    out = Path(cfg.out)
    metrics_path, config_path = out / "metrics.csv", out / RESULT_SET
    has_rows = metrics_path.exists()
    if cfg.overwrite or not (has_rows or config_path.exists()):
        for stale in (metrics_path, config_path, *(out / "traces").glob("*.npz")):
            stale.unlink(missing_ok=True)
        return []
    if not cfg.resume:
        raise ResultSetError(f"{str(out)!r} already holds a result set: pass --resume to add to it, "
                         f"--overwrite to replace it, or choose another --out")
    if not config_path.exists():
        raise ResultSetError(f"{str(metrics_path)!r} has no {RESULT_SET} beside it (an older version's, or "
                         f"not ours), so its config is unknown: pass --overwrite or choose another --out")
    try:
        saved = json.loads(config_path.read_text())
        if not isinstance(saved, dict):
            raise ValueError(f"it holds a {type(saved).__name__}, not a result set's config")
        if isinstance(saved.get("env"), dict):  # in today's key names (an older version's file too)
            saved["env"] = json.loads(json.dumps(EnvConfig.from_dict(saved["env"]).to_dict()))
    except (ValueError, OSError) as err:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise ResultSetError(f"--resume: {str(config_path)!r} is not readable ({first_line(err)}), so "
                             f"the rows' config is unknown: pass --overwrite or choose another --out") from None
    old, new = _flat(saved), _flat(json.loads(json.dumps(result_set_config(cfg))))  # both in JSON form
    changed = sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))
    if changed:
        detail = ", ".join(f"{k}={old.get(k)!r} (now {new.get(k)!r})" for k in changed)
        raise ResultSetError(f"--resume: {str(out)!r} was made with {detail}; resume with the same settings "
                         f"or choose another --out")
    try:
        rows = read_metrics_csv(metrics_path) if has_rows else []
    except (ValueError, OSError) as err:
        raise ResultSetError(f"--resume: {err}; mend the file, pass --overwrite or choose another --out") from None
    return [r for r in rows if r["episode"] != CANONICAL or _traces_intact(out, r["policy"])]


def _traces_intact(out: Path, policy: str) -> bool:
    """Whether a finished canonical episode's traces (the figures' data) are there and
    readable; if not, the episode runs again (it is noise-free: the same row), said in one line."""
    path = trace_file(out, policy)
    try:
        load_traces(path)
        return True
    except (ValueError, FileNotFoundError) as err:
        reason = "is missing" if not path.exists() else f"is damaged ({str(err).split(': ', 1)[-1]})"
        print(f"--resume: {str(path)!r} {reason}: the canonical episode of {policy!r} runs again", file=sys.stderr)
        path.unlink(missing_ok=True)
        return False


def _flat(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def output_files(cfg: EvaluationConfig) -> list[Path]:
    """Every file a run of `cfg` writes in `cfg.out` (besides the traces)."""
    out = Path(cfg.out)
    files = [out / name for name in ("metrics.csv", RESULT_SET, "summary.md", "summary.json")]
    if cfg.figures:
        files += [out / name for name in ("trajectories.png", "max_cost.png", "switching_mode.png",
                                          "communication.png")]
    for name in cfg.policies if cfg.gif or cfg.mp4 else ():
        stem = f"episode_{trace_file(out, name).stem}"
        files += [out / f"{stem}.gif"] * cfg.gif + [out / f"{stem}.mp4"] * cfg.mp4
    return files


def check_outputs(cfg: EvaluationConfig) -> None:
    """`ResultSetError` before anything runs when a file the run will write is a folder (it
    would fail only at the end, after every episode)."""
    for path in output_files(cfg):
        if path.is_dir():
            raise ResultSetError(f"{str(path)!r} is a folder; the evaluation writes a file there: move it or "
                                 f"choose another --out")


def run_evaluation(cfg: EvaluationConfig) -> dict[str, Any]:
    """Run every episode of `cfg` not yet in the result set at `cfg.out` (see
    `open_result_set`), then write metrics.csv, summary.md, summary.json, the figures and
    optionally GIFs. The summaries cover every row of the result set.

    Returns the summary (mean ± std per policy and metric) and the paper-claims rows.
    """
    from tqdm import tqdm

    out = Path(cfg.out)
    check_outputs(cfg)
    (out / "traces").mkdir(parents=True, exist_ok=True)
    done = open_result_set(cfg)
    atomic_write(out / RESULT_SET, json.dumps(result_set_config(cfg), indent=2) + "\n")
    metrics_path = out / "metrics.csv"
    rows = {(r["policy"], r["episode"]): r for r in done}
    specs = episode_specs(cfg.policies, cfg.seeds, cfg.init_noise, cfg.canonical, cfg.env)
    todo = [s for s in specs if (s.policy, s.episode) not in rows]
    bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc="episodes", disable=not cfg.progress)

    def on_done(spec: EpisodeSpec, result: EpisodeResult) -> None:
        rows[(spec.policy, spec.episode)] = result.metrics
        if result.traces:
            save_traces(trace_file(out, spec.policy), result.traces)
        # rewrite after every episode: an interrupted run keeps what it finished
        write_metrics_csv(metrics_path, list(rows.values()))
        bar.update(1)

    runner = Runner(workers=cfg.workers, ray_address=cfg.ray_address)
    if cfg.batched:  # each policy's seeded episodes as the worlds of one batched env
        run_batched(todo, on_done=on_done, runner=runner)
    else:
        run_many(todo, runner, on_done=on_done)
    bar.close()
    # episodes finish in any order across workers: the file lists the rows this run did not ask
    # for first (as the result set held them), then this run's in spec order
    asked = [(s.policy, s.episode) for s in specs]
    all_rows = [r for k, r in rows.items() if k not in set(asked)] + [rows[k] for k in asked]
    write_metrics_csv(metrics_path, all_rows)
    summary = summarise(all_rows)
    claims = paper_claims(summary)
    config = {k: (str(v) if isinstance(v, Path) else v.to_dict() if isinstance(v, EnvConfig) else v)
              for k, v in cfg.__dict__.items()}
    seeds = sorted({r["seed"] for r in all_rows if r["episode"] != CANONICAL})
    header = (
        f"# Baseline evaluation: {cfg.env.scenario} scenario, N = {cfg.env.n_robots}\n\n"
        f"Mean ± std over the episodes of each policy (the episodes column): the canonical "
        f"noise-free episode where run, and seeds {seeds} with init_noise = {cfg.init_noise} m. "
        f"I_MAX is the team's maximum realised cost per step; 'target lost' means a robot farther "
        f"than {LOST_DISTANCE} m from the target (plus how far its slot lies beyond 0.78 m, for the "
        f"outer rings of a large team)."
    )
    atomic_write(out / "summary.md", summary_markdown(summary, claims, header))
    atomic_write(out / "summary.json", summary_json(summary, claims, config))

    if cfg.figures or cfg.gif or cfg.mp4:
        from . import figures

        policies = list(dict.fromkeys(r["policy"] for r in all_rows))
        traces = {p: load_traces(trace_file(out, p)) for p in policies if trace_file(out, p).exists()}
        params = cfg.env.params
        if cfg.figures and traces:
            figures.trajectories(traces, out / "trajectories.png", params.obstacle_radius)
            figures.max_cost(traces, params.Ith, params.dt, out / "max_cost.png")
            if "switching" in traces:
                figures.switching_mode(traces["switching"], params.dt, out / "switching_mode.png")
        if cfg.figures:
            figures.communication(summary, out / "communication.png")
        if cfg.gif or cfg.mp4:
            for name in cfg.policies:
                spec = EpisodeSpec(name, CANONICAL, 0, 0.0, cfg.env)
                frames = run_episode(spec, frame_every=max(1, cfg.env.max_cycles // 150)).traces["frames"]
                stem = f"episode_{trace_file(out, name).stem}"
                if cfg.gif:
                    figures.write_gif(frames, out / f"{stem}.gif")
                if cfg.mp4:
                    figures.write_mp4(frames, out / f"{stem}.mp4")
    return {"summary": summary, "claims": claims}
