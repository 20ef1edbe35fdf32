"""Closed-loop evaluation of policies: per-episode metrics, summaries and the paper's figures.

The evaluation script (`scripts/evaluate_baselines.py`) is a thin front end to this module.
Every metric is computed from what the env reports (realised costs, positions, contacts) and
from the policy's `info` (mode, messages, decision time), so baselines and learned policies
are measured alike.
"""

from __future__ import annotations

import csv
import io
import json
import multiprocessing
import os
import tempfile
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

import gt_tracking_env
from gt_tracking_env import model
from gt_tracking_env.physics import CONTACT_KINDS

from .policies import PAPER_THRESHOLD, POLICIES, make_policy

#: A robot farther than this from the target [m] counts as having lost it (about twice the
#: default formation radius of 0.78 m).
LOST_DISTANCE = 1.5
#: Label of the noise-free episode.
CANONICAL = "canonical"
#: The paper's figure for switching's communication relative to always-Stackelberg.
PAPER_COMM_SHARE = 0.771


@dataclass(frozen=True)
class EpisodeSpec:
    """One evaluation episode.

    Attributes:
        policy: a name in `POLICIES`, or "ppo:<path>" for a saved Stable-Baselines3 model.
        episode: "canonical" (noise-free) or "seed-<k>" (jittered start, seed k).
        seed: the env seed (0 for the canonical episode).
        init_noise: start jitter [m] (0 for the canonical episode).
        scenario, n_robots, max_cycles: env configuration.
        record: keep per-step traces (for figures).
    """

    policy: str
    episode: str
    seed: int
    init_noise: float
    scenario: str = "paper"
    n_robots: int = 3
    max_cycles: int = 6000
    record: bool = False


def episode_specs(
    policies: Sequence[str],
    seeds: Sequence[int],
    init_noise: float,
    canonical: bool = True,
    **env_config: Any,
) -> list[EpisodeSpec]:
    """The canonical episode (if asked) plus one jittered episode per seed, per policy."""
    specs = []
    for name in policies:
        if canonical:
            specs.append(EpisodeSpec(name, CANONICAL, 0, 0.0, record=True, **env_config))
        for k in seeds:
            specs.append(EpisodeSpec(name, f"seed-{k}", int(k), init_noise, **env_config))
    return specs


def check_policy_name(name: str, env_config: dict[str, Any] | None = None) -> None:
    """Raise ValueError unless `name` is a baseline, or "ppo:<path>" of a PPO model that fits
    an env made with `env_config`."""
    if name.startswith("ppo:"):
        policy = make_policy(name)  # ValueError for a missing file or a non-PPO zip
        env = gt_tracking_env.parallel_env(**(env_config or {}))
        env.reset(seed=0)
        policy._check_spaces(env)
        return
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; expected one of {sorted(POLICIES)} or ppo:<path>")


# --- metrics on trajectories (pure functions, tested on hand-made data) -----------------------


def formation_errors(positions: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """Mean distance of the robots to their own slots per step [m]: (T, N, 2) × 2 → (T,)."""
    return np.linalg.norm(positions - slots, axis=-1).mean(axis=-1)


def order_reversed(positions: np.ndarray, slots: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Per step, whether the robots' best assignment to slots is not their own, (T,) bool.

    The best assignment minimises the total robot-to-slot distance (Hungarian method); a
    step counts as reversed when it beats the identity by more than `tol` metres — the
    paper's "reversed alignment" of robots in the formation.
    """
    out = np.zeros(len(positions), dtype=bool)
    for t, (p, s) in enumerate(zip(positions, slots)):
        cost = np.linalg.norm(p[:, None, :] - s[None, :, :], axis=-1)
        rows, cols = linear_sum_assignment(cost)
        out[t] = cost[rows, cols].sum() < np.trace(cost) - tol
    return out


def min_clearances(
    positions: np.ndarray, target: np.ndarray, obstacles: np.ndarray, robot_radius: float, obstacle_radius: float
) -> np.ndarray:
    """Smallest surface-to-surface gap of any robot to a robot, the target or an obstacle per
    step [m] (negative only if discs overlap): (T, N, 2), (T, 2), (M, 2) → (T,)."""
    n = positions.shape[1]
    gaps = [np.linalg.norm(positions - target[:, None, :], axis=-1) - 2 * robot_radius]
    if len(obstacles):
        d = np.linalg.norm(positions[:, :, None, :] - obstacles[None, None], axis=-1)
        gaps.append(d.reshape(len(positions), -1) - robot_radius - obstacle_radius)
    if n > 1:
        d = np.linalg.norm(positions[:, :, None, :] - positions[:, None, :, :], axis=-1)
        iu = np.triu_indices(n, 1)
        gaps.append(d[:, iu[0], iu[1]] - 2 * robot_radius)
    return np.concatenate(gaps, axis=1).min(axis=1)


def communication_ratio(messages: int, steps: int, n_robots: int) -> float:
    """Messages relative to always-Stackelberg on the same episode, which sends N + 1 at every
    step (the episode length is set by the target's route, so it is the same)."""
    return messages / ((n_robots + 1) * steps) if steps else 0.0


# --- running episodes ------------------------------------------------------------------------


@dataclass
class EpisodeResult:
    """Per-episode metrics (one CSV row) and, when recorded, the per-step traces."""

    metrics: dict[str, Any]
    traces: dict[str, np.ndarray] = field(default_factory=dict)


def run_episode(spec: EpisodeSpec, frame_every: int = 0, policy: Any = None) -> EpisodeResult:
    """Run one closed-loop episode and measure it.

    Args:
        spec: what to run.
        frame_every: if > 0, also keep an `rgb_array` frame every that many steps (for GIFs).
        policy: an object with the policy protocol to use instead of loading `spec.policy`
            (which then only labels the results), e.g. a model being trained.
    """
    env = gt_tracking_env.parallel_env(
        scenario=spec.scenario, n_robots=spec.n_robots, max_cycles=spec.max_cycles,
        init_noise=spec.init_noise, render_mode="rgb_array" if frame_every else None,
    )
    if policy is None:
        policy = make_policy(spec.policy)
    obs, _ = env.reset(seed=spec.seed)
    policy.reset(seed=spec.seed)
    n, p = env.n_robots, env.params
    positions, targets, slots, headings = [], [], [], []
    i_max, mean_cost, modes, messages, decision_time, no_pure = [], [], [], [], [], []
    lost, collisions = [], np.zeros(len(CONTACT_KINDS), dtype=np.int64)
    frames = [env.render()] if frame_every else []
    terminated = False
    while env.agents:
        actions = policy.act(obs, env)
        info = policy.info
        obs, rewards, terms, _, infos = env.step(actions)
        state = env.game_state()
        costs = np.array([-rewards[a] for a in env.possible_agents])
        i_max.append(costs.max())
        mean_cost.append(costs.mean())
        modes.append(info.get("mode") == "stackelberg")
        messages.append(int(info.get("messages", 0)))
        decision_time.append(float(info.get("decision_time", 0.0)))
        no_pure.append(info.get("pure") is False)
        for a in env.possible_agents:
            collisions += [infos[a]["collisions"][k] for k in CONTACT_KINDS]
        lost.append(max(infos[a]["distance_to_target"] for a in env.possible_agents) > LOST_DISTANCE)
        positions.append(state.positions)
        targets.append(state.target)
        slots.append(model.realised_slots(state))
        headings.append(state.headings)
        terminated = all(terms.values())
        if frame_every and len(positions) % frame_every == 0:
            frames.append(env.render())
    env.close()

    pos, tgt, slt = np.array(positions), np.array(targets), np.array(slots)
    i_max_a = np.array(i_max)
    ferr = formation_errors(pos, slt)
    reversed_ = order_reversed(pos, slt)
    steps = len(i_max)
    metrics: dict[str, Any] = {
        "policy": spec.policy,
        "episode": spec.episode,
        "seed": spec.seed,
        "init_noise": spec.init_noise,
        "steps": steps,
        "completed": bool(terminated),
        "i_max_mean": float(i_max_a.mean()),
        "i_max_p95": float(np.percentile(i_max_a, 95)),
        "i_max_max": float(i_max_a.max()),
        "mean_cost": float(np.mean(mean_cost)),
        "formation_error_mean": float(ferr.mean()),
        "formation_error_final": float(ferr[-1]),
        "reversal_steps": int(reversed_.sum()),
        "final_order_ok": bool(not reversed_[-1]),
        **{f"collisions_{k}": int(collisions[j]) for j, k in enumerate(CONTACT_KINDS)},
        "min_clearance": float(min_clearances(pos, tgt, env.scenario.obstacles, p.Dr, p.obstacle_radius).min()),
        "lost_steps": int(np.sum(lost)),
        "stackelberg_steps": int(np.sum(modes)),
        "messages": int(np.sum(messages)),
        "comm_ratio": communication_ratio(int(np.sum(messages)), steps, n),
        "no_pure_nash_steps": int(np.sum(no_pure)),
        "decision_time_ms": 1e3 * float(np.mean(decision_time)),
    }
    traces: dict[str, np.ndarray] = {}
    if spec.record:
        traces = {
            "positions": pos.astype(np.float32), "target": tgt.astype(np.float32),
            "slots": slt.astype(np.float32), "i_max": i_max_a, "stackelberg": np.array(modes),
            "route": env.scenario.route, "obstacles": env.scenario.obstacles,
        }
    if frame_every:
        traces["frames"] = np.array(frames)
    return EpisodeResult(metrics, traces)


def run_many(
    specs: Sequence[EpisodeSpec],
    workers: int = 1,
    on_done: Callable[[EpisodeSpec, EpisodeResult], None] | None = None,
) -> list[EpisodeResult]:
    """Run episodes (in a process pool when workers > 1); results in the order of `specs`.

    Each episode is seeded by its spec alone, so the results do not depend on `workers`.
    """
    results: list[EpisodeResult | None] = [None] * len(specs)
    if workers <= 1:
        for k, spec in enumerate(specs):
            results[k] = run_episode(spec)
            if on_done:
                on_done(spec, results[k])
    else:
        # spawn, not fork: a forked child of a process that has loaded torch (PPO) can hang
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(run_episode, spec): k for k, spec in enumerate(specs)}
            for fut in as_completed(futures):
                k = futures[fut]
                results[k] = fut.result()
                if on_done:
                    on_done(specs[k], results[k])
    return [r for r in results if r is not None]


# --- summaries -------------------------------------------------------------------------------

#: Columns of the summary table: (metric, label, format).
SUMMARY_COLUMNS = [
    ("i_max_mean", "I_MAX mean", "{:.2f}"),
    ("i_max_p95", "I_MAX p95", "{:.2f}"),
    ("i_max_max", "I_MAX max", "{:.2f}"),
    ("mean_cost", "mean cost", "{:.2f}"),
    ("formation_error_mean", "formation err [m]", "{:.3f}"),
    ("formation_error_final", "final formation err [m]", "{:.3f}"),
    ("reversal_steps", "reversal steps", "{:.0f}"),
    ("final_order_ok", "final order ok", "{:.2f}"),
    ("collisions_total", "collisions", "{:.1f}"),
    ("min_clearance", "min clearance [m]", "{:.3f}"),
    ("lost_steps", "target-lost steps", "{:.0f}"),
    ("stackelberg_steps", "Stackelberg steps", "{:.0f}"),
    ("comm_ratio", "comm. vs always-Stackelberg", "{:.3f}"),
    ("no_pure_nash_steps", "no-pure-NE steps", "{:.0f}"),
    ("decision_time_ms", "decision [ms]", "{:.3f}"),
]


def collisions_total(metrics: dict[str, Any]) -> float:
    """Contacts of every kind in one episode's metrics row."""
    return sum(float(metrics[f"collisions_{k}"]) for k in CONTACT_KINDS)


def summarise(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Mean and standard deviation over episodes, per policy and metric."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for name in dict.fromkeys(r["policy"] for r in rows):
        sub = [r for r in rows if r["policy"] == name]
        stats: dict[str, dict[str, float]] = {"episodes": {"mean": float(len(sub)), "std": 0.0}}
        for key, _, _ in SUMMARY_COLUMNS:
            values = [collisions_total(r) if key == "collisions_total" else float(r[key]) for r in sub]
            stats[key] = {"mean": float(np.mean(values)), "std": float(np.std(values))}
        out[name] = stats
    return out


def paper_claims(summary: dict[str, dict[str, dict[str, float]]]) -> list[tuple[str, str, str, str]]:
    """The paper's claims beside what we measured: (claim, paper, ours, verdict) rows."""
    rows = []
    if "switching" in summary:
        share = summary["switching"]["comm_ratio"]["mean"]
        rows.append((
            "switching's communication as a share of always-Stackelberg's", f"{PAPER_COMM_SHARE:.1%}",
            f"{share:.1%}", "lower than always-Stackelberg" if share < 1 else "not lower",
        ))
    if "switching" in summary and "nash" in summary:
        for key, label in (
            ("i_max_mean", "mean team maximum cost I_MAX"),
            ("formation_error_mean", "mean formation error [m]"),
            ("reversal_steps", "steps with reversed order"),
        ):
            sw, na = summary["switching"][key]["mean"], summary["nash"][key]["mean"]
            verdict = _compare(sw, na)
            rows.append((f"switching vs Nash: {label}", "switching better", f"{sw:.3f} vs {na:.3f}", verdict))
        sw, na = summary["switching"]["final_order_ok"]["mean"], summary["nash"]["final_order_ok"]["mean"]
        rows.append((
            "final formation order kept (share of episodes)", "switching yes, Nash no",
            f"switching {sw:.2f}, Nash {na:.2f}", "agrees" if sw == 1 and na < 1 else "differs",
        ))
    return rows


def _compare(switching: float, nash: float, rel: float = 0.005) -> str:
    """Lower is better; within `rel` (0.5 %) of each other counts as about equal."""
    if abs(switching - nash) <= rel * max(abs(nash), abs(switching), 1e-12):
        return "about equal (within 0.5 %)"
    return "switching better" if switching < nash else "Nash better"


def summary_markdown(summary: dict, claims: list[tuple[str, str, str, str]], header: str) -> str:
    cols = ["policy", "episodes"] + [label for _, label, _ in SUMMARY_COLUMNS]
    lines = [header, "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for name, stats in summary.items():
        cells = [name, f"{stats['episodes']['mean']:.0f}"]
        for key, _, fmt in SUMMARY_COLUMNS:
            m, s = stats[key]["mean"], stats[key]["std"]
            cells.append(f"{fmt.format(m)} ± {fmt.format(s)}")
        lines.append("| " + " | ".join(cells) + " |")
    if claims:
        lines += ["", "## The paper's claims beside ours", "", "| claim | paper | ours | verdict |", "|---|---|---|---|"]
        lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in claims]
    return "\n".join(lines) + "\n"


# --- files -----------------------------------------------------------------------------------


def atomic_write(path: Path, data: bytes | str) -> None:
    """Write to a temporary file in the same folder, then rename over `path`."""
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


METRIC_FIELDS = [
    "policy", "episode", "seed", "init_noise", "steps", "completed", "i_max_mean", "i_max_p95",
    "i_max_max", "mean_cost", "formation_error_mean", "formation_error_final", "reversal_steps",
    "final_order_ok", *[f"collisions_{k}" for k in CONTACT_KINDS], "min_clearance", "lost_steps",
    "stackelberg_steps", "messages", "comm_ratio", "no_pure_nash_steps", "decision_time_ms",
]


def write_metrics_csv(path: Path, rows: Iterable[dict[str, Any]]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=METRIC_FIELDS)
    writer.writeheader()
    for r in rows:
        writer.writerow({k: r[k] for k in METRIC_FIELDS})
    atomic_write(path, buf.getvalue())


_INT_FIELDS = {
    "seed", "steps", "reversal_steps", *[f"collisions_{k}" for k in CONTACT_KINDS], "lost_steps",
    "stackelberg_steps", "messages", "no_pure_nash_steps",
}
_BOOL_FIELDS = {"completed", "final_order_ok"}
_STR_FIELDS = {"policy", "episode"}


def read_metrics_csv(path: Path) -> list[dict[str, Any]]:
    """Rows of an existing metrics.csv, typed as `run_episode` makes them (for `--resume`)."""
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            missing = set(METRIC_FIELDS) - set(r)
            if missing:
                raise ValueError(f"{path} lacks columns {sorted(missing)}; not a metrics.csv of this version")
            rows.append({
                k: v if k in _STR_FIELDS else (v == "True") if k in _BOOL_FIELDS
                else int(v) if k in _INT_FIELDS else float(v)
                for k, v in r.items()
            })
    return rows


def save_traces(path: Path, traces: dict[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **traces)
    atomic_write(path, buf.getvalue())


def load_traces(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def trace_file(out: Path, policy: str) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in policy)
    return out / "traces" / f"{safe}.npz"


def summary_json(summary: dict, claims: list, config: dict) -> str:
    return json.dumps(
        {"config": config, "policies": summary,
         "paper_claims": [dict(zip(("claim", "paper", "ours", "verdict"), c)) for c in claims]},
        indent=2,
    )


# --- the whole evaluation --------------------------------------------------------------------


@dataclass(frozen=True)
class EvaluationConfig:
    """Everything `run_evaluation` needs (the script's arguments)."""

    out: Path
    policies: tuple[str, ...] = ("nash", "stackelberg", "switching", "team_optimum", "straight", "random")
    scenario: str = "paper"
    n_robots: int = 3
    max_cycles: int = 6000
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
    specs = episode_specs(
        cfg.policies, cfg.seeds, cfg.init_noise, cfg.canonical,
        scenario=cfg.scenario, n_robots=cfg.n_robots, max_cycles=cfg.max_cycles,
    )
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
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in cfg.__dict__.items()}
    header = (
        f"# Baseline evaluation: {cfg.scenario} scenario, N = {cfg.n_robots}\n\n"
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
        params = gt_tracking_env.Params()
        if cfg.figures and traces:
            figures.trajectories(traces, out / "trajectories.png", params.obstacle_radius)
            figures.max_cost(traces, PAPER_THRESHOLD, params.dt, out / "max_cost.png")
            if "switching" in traces:
                figures.switching_mode(traces["switching"], params.dt, out / "switching_mode.png")
        if cfg.figures:
            figures.communication(summary, out / "communication.png")
        if cfg.gif:
            for name in cfg.policies:
                spec = EpisodeSpec(name, CANONICAL, 0, 0.0, cfg.scenario, cfg.n_robots, cfg.max_cycles)
                frames = run_episode(spec, frame_every=max(1, cfg.max_cycles // 150)).traces["frames"]
                figures.write_gif(frames, out / f"episode_{trace_file(out, name).stem}.gif")
    return {"summary": summary, "claims": claims}


def _ordered(specs: Sequence[EpisodeSpec], rows: dict) -> list[tuple[str, str]]:
    return [(s.policy, s.episode) for s in specs if (s.policy, s.episode) in rows]


def console_summary(result: dict[str, Any]) -> str:
    """A one-screen summary for the terminal."""
    keys = [("i_max_mean", "I_MAX"), ("formation_error_mean", "form.err"), ("reversal_steps", "revers."),
            ("collisions_total", "collis."), ("comm_ratio", "comm"), ("decision_time_ms", "ms/step")]
    lines = [f"{'policy':<16}" + "".join(f"{label:>11}" for _, label in keys)]
    for name, stats in result["summary"].items():
        lines.append(f"{name:<16}" + "".join(f"{stats[k]['mean']:>11.3f}" for k, _ in keys))
    for claim, paper, ours, verdict in result["claims"]:
        lines.append(f"- {claim}: paper {paper}; ours {ours} ({verdict})")
    return "\n".join(lines)
