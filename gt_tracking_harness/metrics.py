"""The episode metrics: one record of their names, types, labels and uses, and the pure
functions that compute them from trajectories.

`METRICS` is the vocabulary every other part derives from: the CSV columns of `metrics.csv`,
the columns of the summaries, and the metrics recorded during training. Every metric is
computed from what the env reports (realised costs, positions, contacts) and from the
policy's `info` (mode, messages, decision time), so baselines and learned policies are
measured alike.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gt_tracking_env.model import FORMATION_RADIUS
from gt_tracking_env.physics import CONTACT_KINDS

#: A robot farther than this from the target [m] counts as having lost it (about twice the
#: default formation radius of 0.78 m); a slot farther out moves its robot's limit with it.
LOST_DISTANCE = 1.5


def lost_distances(formation_offsets: np.ndarray) -> np.ndarray:
    """Each robot's target-lost distance [m], (N,): `LOST_DISTANCE`, plus how far its slot
    lies beyond the N-gon radius of 0.78 m (the outer rings of a large team)."""
    reach = np.linalg.norm(np.asarray(formation_offsets, dtype=float), axis=1)
    return LOST_DISTANCE + np.maximum(0.0, reach - FORMATION_RADIUS)


@dataclass(frozen=True)
class Metric:
    """One metric of an episode.

    Attributes:
        name: the CSV column (and summary key).
        kind: its type in a row: str, int, float or bool.
        label: column title in the summaries; None keeps it out of them.
        fmt: number format in the summaries.
        training: recorded by the evaluations during training.
        derive: for a metric computed from the other columns of a row (not stored in the CSV).
    """

    name: str
    kind: type
    label: str | None = None
    fmt: str = "{:.3f}"
    training: bool = False
    derive: Callable[[dict[str, Any]], float] | None = None


def collisions_total(row: dict[str, Any]) -> float:
    """Contacts of every kind in one episode's metrics row."""
    return sum(float(row[f"collisions_{k}"]) for k in CONTACT_KINDS)


METRICS: tuple[Metric, ...] = (
    Metric("policy", str),
    Metric("episode", str),
    Metric("seed", int),
    Metric("init_noise", float),
    Metric("steps", int),
    Metric("completed", bool, training=True),
    Metric("i_max_mean", float, "I_MAX mean", "{:.2f}", training=True),
    Metric("i_max_p95", float, "I_MAX p95", "{:.2f}", training=True),
    Metric("i_max_max", float, "I_MAX max", "{:.2f}"),
    Metric("mean_cost", float, "mean cost", "{:.2f}", training=True),
    Metric("formation_error_mean", float, "formation err [m]", "{:.3f}", training=True),
    Metric("formation_error_final", float, "final formation err [m]", "{:.3f}", training=True),
    Metric("reversal_steps", int, "reversal steps", "{:.0f}", training=True),
    Metric("final_order_ok", bool, "final order ok", "{:.2f}"),
    Metric("angular_reversal_steps", int, "angular reversal steps", "{:.0f}", training=True),
    *(Metric(f"collisions_{k}", int) for k in CONTACT_KINDS),
    Metric("collisions_total", float, "collisions", "{:.1f}", training=True, derive=collisions_total),
    Metric("min_clearance", float, "min clearance [m]", "{:.3f}", training=True),
    Metric("lost_steps", int, "target-lost steps", "{:.0f}", training=True),
    Metric("stackelberg_steps", int, "Stackelberg steps", "{:.0f}"),
    Metric("messages", int),
    Metric("comm_ratio", float, "comm. vs always-Stackelberg", "{:.3f}"),
    Metric("no_pure_nash_steps", int, "no-pure-NE steps", "{:.0f}"),
    Metric("decision_time_ms", float, "decision [ms]", "{:.3f}"),
    # the game view (gt_tracking_harness.game_view): the played joint action in the paper's game
    Metric("regret_mean", float, "regret", "{:.1e}", training=True),
    Metric("nash_agreement", float, "= Nash", "{:.2f}", training=True),
    Metric("switching_agreement", float, "= switching", "{:.2f}", training=True),
)
BY_NAME = {m.name: m for m in METRICS}
#: Columns of metrics.csv, in order.
CSV_COLUMNS = [m.name for m in METRICS if m.derive is None]
#: Metrics in the summary tables, in order.
SUMMARY_METRICS = [m for m in METRICS if m.label is not None]
#: Metrics recorded at each evaluation during training.
TRAINING_METRICS = [m.name for m in METRICS if m.training]


def value(row: dict[str, Any], name: str) -> Any:
    """A metric of a row, derived ones included."""
    metric = BY_NAME[name]
    return metric.derive(row) if metric.derive else row[name]


def parse_row(raw: dict[str, str]) -> dict[str, Any]:
    """A metrics.csv row read as text, typed as `run_episode` makes it."""
    return {k: _typed(k, v) for k, v in raw.items() if k in BY_NAME}


def _typed(name: str, text: Any) -> Any:
    """One cell read as its metric's kind; ValueError naming the column and the cell."""
    kind = BY_NAME[name].kind
    if not isinstance(text, str):
        raise ValueError(f"column {name!r} is empty (a truncated row?)")
    if kind is bool:
        if text not in ("True", "False"):
            raise ValueError(f"column {name!r} holds {text!r}, not True or False")
        return text == "True"
    try:
        return kind(text)
    except ValueError:
        raise ValueError(f"column {name!r} holds {text!r}, not a{'n' if kind is int else ''} "
                         f"{kind.__name__}") from None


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
    if len(positions) == 0:
        return out
    costs = np.linalg.norm(positions[:, :, None, :] - slots[:, None, :, :], axis=-1)  # (T, N, N)
    # where every robot's own slot is its nearest, the identity totals the row minima, a lower
    # bound of every assignment: nothing beats it, no assignment needs solving
    own = np.diagonal(costs, axis1=1, axis2=2)
    unsure = np.flatnonzero((own > costs.min(axis=2)).any(axis=1))
    n = positions.shape[1]
    if n <= PERMUTED_MAX_N:  # every assignment of those steps at once (N! of them), summed in row order as below
        perms = np.array(list(itertools.permutations(range(n))))
        best = costs[unsure][:, np.arange(n), perms].sum(axis=2).min(axis=1)
        out[unsure] = best < np.trace(costs[unsure], axis1=1, axis2=2) - tol
        return out
    from scipy.optimize import linear_sum_assignment  # here: scipy.optimize takes 0.3 s to import

    for t in unsure:
        rows, cols = linear_sum_assignment(costs[t])
        out[t] = costs[t][rows, cols].sum() < np.trace(costs[t]) - tol
    return out


#: Largest team whose best assignment `order_reversed` finds over all N! permutations (a
#: step's 6 at N = 3), vectorised over the steps, rather than by the Hungarian method step by
#: step (a demo batch's 11 episodes: 0.2 s of its 2.6).
PERMUTED_MAX_N = 5


#: Steps in a row the robots' angular order must differ from their slots' to count (1 s).
ANGULAR_REVERSAL_MIN_STEPS = 10


def angular_order_differs(positions: np.ndarray, slots: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per step, whether the robots' cyclic order about the target differs from their slots'
    cyclic order (a rotation of the same sequence counts as the same order), (T,) bool:
    (T, N, 2), (T, N, 2), (T, 2) → (T,). With N <= 2 every cyclic order is the same."""
    robot_angles = np.arctan2(positions[..., 1] - target[:, None, 1], positions[..., 0] - target[:, None, 0])
    slot_angles = np.arctan2(slots[..., 1] - target[:, None, 1], slots[..., 0] - target[:, None, 0])
    robots, slots_order = np.argsort(robot_angles, axis=1), np.argsort(slot_angles, axis=1)
    if robots.size == 0:
        return np.zeros(len(positions), dtype=bool)
    n = robots.shape[1]
    start = np.argmax(robots == slots_order[:, :1], axis=1)  # where the slots' first robot sits
    rolled = np.take_along_axis(robots, (start[:, None] + np.arange(n)) % n, axis=1)
    return (rolled != slots_order).any(axis=1)


def sustained(mask: np.ndarray, min_steps: int) -> np.ndarray:
    """The steps of `mask` that belong to a run of at least `min_steps` True steps in a row."""
    out = np.zeros_like(mask, dtype=bool)
    start = None
    for t, value in enumerate(np.append(mask, False)):
        if value and start is None:
            start = t
        elif not value and start is not None:
            if t - start >= min_steps:
                out[start:t] = True
            start = None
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
