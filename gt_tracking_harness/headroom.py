"""The headroom study (docs/headroom.md): how far above the one-step equilibria a far-sighted
controller gets, with the rollout planner (`baselines.rollout`) over the switching controller.

- `sweep`: the canonical paper episode for the base controller and the planner at horizons H,
  for objectives with and without the formation term; I_MAX, formation error, contacts,
  target-lost steps and decision time per row (traces kept, for `mechanism`).
- `mechanism`: why lookahead on the summed I_MAX alone loses: each robot's distance to the
  target along the canonical episode (base against planner), and the radius that minimises one
  robot's cohesion and collision terms (K2·r + K1/r, Eqs. 15-16).
- `evaluate`: the evaluation script's 11 paper episodes (canonical + seeds 0-9 jittered) for
  the base and chosen planners: mean and 95 % interval per metric, and the wall time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from gt_tracking_env import EnvConfig

from .episodes import CANONICAL, EpisodeSpec, run_many
from .execution import Runner
from .metrics import value
from .reproduction import ci95

#: Spans of the canonical episode (steps of dt = 0.1 s): the whole, before the first obstacle,
#: between it and the route's second turn (110-380 s), after.
SPANS = {"whole": slice(None), "0-110 s": slice(0, 1100), "110-380 s": slice(1100, 3800), "380 s-end": slice(3800, None)}
#: The metrics of the study's tables, in order.
METRICS = ("i_max_mean", "i_max_p95", "formation_error_mean", "collisions_total", "lost_steps", "decision_time_ms")


def planner(horizon: int, formation_weight: float = 0.0, candidates: str = "deviations", base: str = "switching") -> str:
    """The policy name of a planner (as `make_policy` and the evaluation script take it)."""
    if horizon == 0:
        return base
    return (f"rollout(horizon={horizon},candidates={candidates},formation_weight={formation_weight:g}"
            + (f",base={base})" if base != "switching" else ")"))


def sweep(horizons: Sequence[int], weights: Sequence[float], runner: Runner, max_cycles: int = 6000,
          candidates: str = "deviations") -> tuple[list[dict[str, Any]], dict[str, dict[str, np.ndarray]]]:
    """Rows (one per policy: the base, then each weight × horizon) and traces of the canonical
    episode."""
    env = EnvConfig(max_cycles=max_cycles)
    names = ["switching"] + [planner(h, w, candidates) for w in weights for h in horizons if h > 0]
    specs = [EpisodeSpec(name, CANONICAL, 0, 0.0, env, record=True) for name in names]
    results = run_many(specs, runner)
    rows, traces = [], {}
    for spec, result, name in zip(specs, results, names):
        row = {"policy": name, **{m: value(result.metrics, m) for m in METRICS}}
        settings = _settings(name)
        row["horizon"], row["formation_weight"] = settings.get("horizon", 0), settings.get("formation_weight", 0.0)
        rows.append(row)
        traces[name] = result.traces
    return rows, traces


def _settings(name: str) -> dict[str, Any]:
    from baselines.policies import parse_settings

    return parse_settings(name)[1]


def evaluate(policies: Sequence[str], runner: Runner, seeds: Sequence[int] = tuple(range(10)),
             init_noise: float = 0.05, env: EnvConfig | None = None) -> tuple[list[dict[str, Any]], float]:
    """Per-policy mean ± 95 % interval over the canonical episode (seed 0, no jitter) and the
    seeded ones (the evaluation script's episodes) of `env` (default: the paper scenario), and
    the wall time of all episodes [s]."""
    env = EnvConfig() if env is None else env
    specs = []
    for name in policies:
        specs.append(EpisodeSpec(name, CANONICAL, 0, 0.0, env))
        specs += [EpisodeSpec(name, f"seed-{k}", int(k), init_noise, env) for k in seeds]
    start = time.perf_counter()
    results = run_many(specs, runner)
    wall = time.perf_counter() - start
    rows = []
    for name in policies:
        mine = [r.metrics for s, r in zip(specs, results) if s.policy == name]
        row: dict[str, Any] = {"policy": name, "episodes": len(mine)}
        for m in METRICS:
            mean, half = ci95([float(value(x, m)) for x in mine])
            row[m], row[f"{m}_ci95"] = mean, half
        row["episode_wall_s"] = wall  # the whole evaluation, every policy, on `runner`
        rows.append(row)
    return rows, wall


def best_radius(params: Any) -> float:
    """The distance r from the target that minimises one robot's collision and cohesion terms
    when the target is its nearest body and the team centre sits on the target: K1/r + K2·r
    (Eqs. 15-16) is least at r = sqrt(K1/K2)."""
    k1, k2 = float(np.mean(params.K1)), float(np.mean(params.K2))
    return math.sqrt(k1 / k2)


def distances_to_target(trace: dict[str, np.ndarray]) -> np.ndarray:
    """Each robot's distance to the target at every step, (T, N) [m]."""
    return np.linalg.norm(trace["positions"] - trace["target"][:, None, :], axis=2)


def mechanism_figure(traces: dict[str, dict[str, np.ndarray]], names: Sequence[str], labels: Sequence[str],
                     radius: float, slot_radius: float, dt: float, path: Any) -> Any:
    """Each robot's distance to the target and I_MAX along the canonical episode (running means
    over 200 steps), one column per policy."""
    import matplotlib.pyplot as plt

    from .figures import save_figure

    fig, axes = plt.subplots(2, len(names), figsize=(4.2 * len(names), 6), sharex=True, sharey="row", squeeze=False)
    for col, (name, label) in enumerate(zip(names, labels)):
        d = distances_to_target(traces[name])
        window = max(1, min(200, len(d) // 4))
        kernel = np.ones(window) / window
        t = np.arange(len(d)) * dt
        ax = axes[0, col]
        for i in range(d.shape[1]):
            ax.plot(t[window - 1:], np.convolve(d[:, i], kernel, mode="valid"), label=f"robot {i}")
        ax.axhline(slot_radius, color="k", lw=0.8, ls="--", label="slot radius")
        ax.axhline(radius, color="r", lw=0.8, ls=":", label=r"$\sqrt{K_1/K_2}$")
        ax.set_title(label)
        i_max = traces[name]["i_max"]
        axes[1, col].plot(t[window - 1:], np.convolve(i_max, kernel, mode="valid"), color="k")
        axes[1, col].set_xlabel("time [s]")
    axes[0, 0].set_ylabel("distance to target [m]\n(running mean)")
    axes[1, 0].set_ylabel("I_MAX (running mean)")
    axes[0, 0].legend(fontsize=7, loc="lower left")
    return save_figure(fig, path)


def curve_figure(rows: Sequence[dict[str, Any]], base: float, path: Any) -> Any:
    """I_MAX of the canonical episode against H, one line per formation weight, the base as a
    horizontal line."""
    import matplotlib.pyplot as plt

    from .figures import save_figure

    fig, ax = plt.subplots(figsize=(6, 4))
    for w in sorted({r["formation_weight"] for r in rows if r["horizon"] > 0}):
        mine = sorted((r["horizon"], r["i_max_mean"]) for r in rows if r["horizon"] > 0 and r["formation_weight"] == w)
        ax.plot([h for h, _ in mine], [v for _, v in mine], marker="o", label=f"rollout, w_f = {w:g}")
    ax.axhline(base, color="k", ls="--", label="switching (H = 0)")
    ax.set_xscale("log")
    ax.set_xlabel("horizon H [control periods]")
    ax.set_ylabel("mean I_MAX, canonical episode")
    ax.legend()
    return save_figure(fig, path)


def max_robot_terms(trace: dict[str, np.ndarray], params: Any, window: slice = slice(None)) -> dict[str, float]:
    """The weighted cost terms K1·I1 … K4·I4 (Eqs. 15-18, realised) of the robot with the
    largest cost, averaged over the steps of `window`, and that robot's mean distance to the
    target [m]: which term the team's maximum cost is made of."""
    from gt_tracking_env import model

    pos, tgt, slots = (trace[k].astype(float) for k in ("positions", "target", "slots"))
    n = pos.shape[1]
    weights, iref3, gaps = params.weights(n), params.iref3(n), model.i1_gaps(params)
    sums, dist, count = np.zeros(4), 0.0, 0
    for t in range(len(pos))[window]:
        terms = model.cost_elements(pos[t], tgt[t], trace["obstacles"], slots[t], iref3, gaps) * weights
        top = int(np.argmax(terms.sum(axis=1)))
        sums += terms[top]
        dist += float(np.linalg.norm(pos[t, top] - tgt[t]))
        count += 1
    out = {f"K{k + 1}I{k + 1}": float(sums[k] / count) for k in range(4)}
    out["max_robot_distance"] = dist / count
    return out
