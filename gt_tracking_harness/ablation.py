"""The learned-policy ablation: each method's trained actors (one per training seed) on the
evaluation episodes, beside the controllers, as one table of mean ± std over training seeds,
and the methods' validation learning curves in one figure.

A method is a label and its actor files (`.pt`, one per training seed) or SB3 zips; every
policy runs the evaluation script's episodes (the canonical episode and seeds 0..9, jitter
0.05 m) on the same env, through `run_batched`. Training cost is the whole run's (see
`actor_run_cost`): agent-steps and wall time of every round or update, the start's included.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gt_tracking_env import EnvConfig

from . import figures
from .episodes import episode_specs, run_batched
from .execution import Runner
from .run_records import EVALUATIONS, mean_metrics, read_evaluations

#: The table's metrics: per-episode means over the 11 episodes, then mean ± std over seeds.
TABLE_METRICS = (("i_max_mean", "I_MAX", "{:.2f}"), ("formation_error_mean", "formation err [m]", "{:.3f}"),
                 ("collisions_total", "contacts / episode", "{:.2f}"), ("lost_steps", "target-lost steps / episode", "{:.0f}"))


@dataclass(frozen=True)
class Method:
    """One row: a label and its policies (e.g. "actor:runs/x/actor.pt", one per training seed)."""

    label: str
    policies: tuple[str, ...]


def parse_method(text: str) -> Method:
    """"LABEL=PATH[,PATH...]" → a Method; .pt files are actors, .zip files SB3 models, and a bare
    controller name (nash, switching, ...) stands for itself."""
    label, sep, paths = text.partition("=")
    if not sep or not label.strip() or not paths.strip():
        raise ValueError(f"expected LABEL=PATH[,PATH...], got {text!r}")
    policies = []
    for item in filter(None, (p.strip() for p in paths.split(","))):
        if item.endswith(".pt"):
            policies.append(f"actor:{item}")
        elif item.endswith(".zip"):
            policies.append(f"ppo:{item}")
        else:
            policies.append(item)
    return Method(label.strip(), tuple(policies))


def training_cost(policy: str) -> tuple[float, float] | None:
    """(agent-steps, wall seconds) of the training that made a learned policy, None for a
    controller: for an actor, `actor_run_cost`; for an SB3 zip, its run.json."""
    kind, _, path = policy.partition(":")
    if kind == "actor":
        return actor_run_cost(Path(path))
    if kind == "ppo":
        run = Path(path).with_name(Path(path).name.replace(".zip", ".run.json"))
        if not run.is_file():
            run = Path(path).parent / "run.json"
        data = json.loads(run.read_text())
        return float(data["timesteps"]), float(data["wall_time_s"])
    return None


def actor_run_cost(path: Path) -> tuple[float, float]:
    """The whole run behind an actor file: for a run's actor.pt / actor_last.pt, the run's
    run.json (every round or update, the ones after the selected checkpoint included) plus, for
    a fine-tuned actor, its --init's run; for another actor file (e.g. actors/round_000.pt),
    the training up to it, from its meta."""
    run, args = path.parent / "run.json", path.parent / "args.json"
    if path.name in ("actor.pt", "actor_last.pt") and run.is_file() and args.is_file():
        data = json.loads(run.read_text())
        steps, wall = float(data["timesteps"]), float(data["wall_time_s"])
        init = json.loads(args.read_text()).get("init", "")
        if init:
            more = actor_run_cost(Path(init))
            steps, wall = steps + more[0], wall + more[1]
        return steps, wall
    from baselines.actor import load_actor

    meta = load_actor(path)[1]["meta"]
    if not {"timesteps", "wall_time_s"} <= set(meta):
        raise ValueError(f"actor file {str(path)!r} does not record its training's timesteps and wall time")
    return float(meta["timesteps"]), float(meta["wall_time_s"])


def evaluate_methods(methods: Sequence[Method], env: EnvConfig, seeds: Sequence[int] = tuple(range(10)),
                     init_noise: float = 0.05, runner: Runner = Runner(workers=2)) -> list[dict[str, Any]]:
    """One dict per method: its per-policy metric means over the episodes, their mean and std
    over the method's policies, and the training cost."""
    costs_of = {p: training_cost(p) for m in methods for p in m.policies}  # before the episodes: fail fast
    names = [p for m in methods for p in m.policies]
    specs = episode_specs(list(dict.fromkeys(names)), seeds, init_noise, True, env)
    results = run_batched(specs, runner=runner)
    by_policy: dict[str, list[dict[str, Any]]] = {}
    for spec, result in zip(specs, results):
        by_policy.setdefault(spec.policy, []).append(result.metrics)
    out = []
    for method in methods:
        per_policy = {p: mean_metrics(by_policy[p], [k for k, *_ in TABLE_METRICS]) for p in method.policies}
        costs = [costs_of[p] for p in method.policies]
        row: dict[str, Any] = {"label": method.label, "policies": list(method.policies), "per_policy": per_policy,
                               "episodes": len(by_policy[method.policies[0]])}
        for key, *_ in TABLE_METRICS:
            values = [per_policy[p][key] for p in method.policies]
            row[key] = {"mean": float(np.mean(values)), "std": float(np.std(values, ddof=1)) if len(values) > 1 else 0.0,
                        "n": len(values)}
        if all(c is not None for c in costs):
            row["agent_steps"] = float(np.mean([c[0] for c in costs]))
            row["wall_time_s"] = float(np.mean([c[1] for c in costs]))
        out.append(row)
    return out


def table_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """The ablation table: method | seeds | agent-steps | wall time | metrics (mean ± std over seeds)."""
    head = ["method", "training seeds", "agent-steps", "wall time"] + [label for _, label, _ in TABLE_METRICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        n = row[TABLE_METRICS[0][0]]["n"]
        steps = f"{row['agent_steps'] / 1e6:.2f}M" if "agent_steps" in row else "—"
        wall = f"{row['wall_time_s'] / 60:.1f} min" if "wall_time_s" in row else "—"
        cells = [row["label"], str(n) if "agent_steps" in row else "—", steps, wall]
        for key, _, fmt in TABLE_METRICS:
            m = row[key]
            cells.append(fmt.format(m["mean"]) + (f" ± {fmt.format(m['std'])}" if m["n"] > 1 else ""))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def validation_curve(path: Path) -> list[dict[str, float]]:
    """The validation rows (evaluations.csv) of the run that made an actor file, preceded, for a
    fine-tuned actor, by its start's run, timesteps counted from the start of the whole recipe."""
    rows = read_evaluations(path.parent / EVALUATIONS)
    args = path.parent / "args.json"
    init = json.loads(args.read_text()).get("init", "") if args.is_file() and rows else ""
    if not init:
        return rows
    offset = actor_run_cost(Path(init))[0]
    return validation_curve(Path(init)) + [{**r, "timesteps": r["timesteps"] + offset} for r in rows]


def validation_references(methods: Sequence[Method]) -> dict[str, dict[str, float]]:
    """The controllers' metrics on the validation episodes, as the first run folder's run.json
    records them (a MAPPO run: Nash and switching; an imitation run: its teacher)."""
    for method in methods:
        for policy in method.policies:
            kind, _, file = policy.partition(":")
            run = Path(file).parent / "run.json"
            if kind == "actor" and run.is_file():
                data = json.loads(run.read_text())
                if "references_validation" in data:
                    return data["references_validation"]
    return {}


def learning_curves(methods: Sequence[Method], path: Path) -> Path | None:
    """The validation curves (evaluations.csv beside each actor file) of the learned methods, one
    colour per method, one line per training seed, the controllers' validation levels dashed;
    None when no method has any."""
    series = []
    for method in methods:
        runs = [validation_curve(Path(p.partition(":")[2])) for p in method.policies if p.startswith("actor:")]
        if any(runs):
            series.append((method.label, [rows for rows in runs if rows]))
    if not series:
        return None
    return figures.learning_curves(
        series, path, validation_references(methods),
        title="Learned policies: validation on random scenarios (seeds disjoint from the evaluation)",
        xlabel="agent-steps (imitation + fine-tuning)")
