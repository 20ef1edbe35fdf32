"""The paper's estimation, prediction and cost model (Eqs. 4-18), in pure numpy.

This module is the single source of truth for the maths: the environment's reward and the
game-theoretic baselines both call it. Every function cites the equation it implements, with
the gaps the paper leaves resolved as in SPEC.md. Units: metres, seconds, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from .params import Params

#: Angular-velocity choices of Eq. 8 [rad/s], indexed by the action d in {0, 1, 2}.
OMEGAS = np.array([-np.pi / 6, 0.0, np.pi / 6])
#: Number of actions per robot.
N_ACTIONS = 3
#: Floor on distances inside I1 (Eq. 15), so that the inverse stays finite.
EPS_DISTANCE = 1e-9
#: Displacement below which Eq. 7's route direction falls back to the true heading [m].
MIN_DISPLACEMENT = 1e-9
#: Largest team for which the full cost tensor (3^N joint actions) is built.
MAX_TENSOR_ROBOTS = 10


def _norm(v: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis of length 2 (cheaper than np.linalg.norm)."""
    return np.hypot(v[..., 0], v[..., 1])


@dataclass(frozen=True, eq=False)
class GameState:
    """What every robot knows at t_n (the camera model of SPEC.md), as read-only arrays.

    Attributes:
        positions: p_i(t_n), shape (N, 2) [m].
        prev_positions: p_i(t_{n-1}), shape (N, 2) [m].
        headings: true headings θ_i(t_n), shape (N,) [rad].
        prev_v: v_i(t_{n-1}), shape (N,) [m/s].
        prev_omega: ω_i(t_{n-1}), shape (N,) [rad/s].
        target: g(t_n), shape (2,) [m].
        prev_target: g(t_{n-1}), shape (2,) [m].
        target_heading: direction of the target's current route leg [rad].
        obstacles: o_k, shape (M, 2) [m].
        params: the Table 1 parameters.
        formation_offsets: f_i in the target's frame (x forward), shape (N, 2) [m].
        iref3: Iref3_i, shape (N,) [m].
    """

    positions: np.ndarray
    prev_positions: np.ndarray
    headings: np.ndarray
    prev_v: np.ndarray
    prev_omega: np.ndarray
    target: np.ndarray
    prev_target: np.ndarray
    target_heading: float
    obstacles: np.ndarray
    params: Params
    formation_offsets: np.ndarray
    iref3: np.ndarray

    def __post_init__(self) -> None:
        for name in (
            "positions", "prev_positions", "headings", "prev_v", "prev_omega",
            "target", "prev_target", "obstacles", "formation_offsets", "iref3",
        ):
            value = getattr(self, name)
            if isinstance(value, np.ndarray) and value.dtype == float and not value.flags.writeable:
                continue  # already a frozen float array: share it
            arr = np.array(value, dtype=float)
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "target_heading", float(self.target_heading))

    @property
    def n_robots(self) -> int:
        return self.positions.shape[0]


# --- Estimation and prediction (Eqs. 4-12) -------------------------------------------------


def target_velocity(target: np.ndarray, prev_target: np.ndarray, dt: float) -> np.ndarray:
    """Eq. 5: the target's velocity estimated by a finite difference, shape (2,) [m/s]."""
    return (np.asarray(target) - np.asarray(prev_target)) / dt


def predict_target(target: np.ndarray, prev_target: np.ndarray) -> np.ndarray:
    """Eq. 6: the target one control period ahead, ĝ = g(t_n) + (g(t_n) − g(t_{n−1})), (2,)."""
    target = np.asarray(target)
    return 2.0 * target - np.asarray(prev_target)


def route_directions(
    positions: np.ndarray, prev_positions: np.ndarray, headings: np.ndarray
) -> np.ndarray:
    """Eq. 7: Θ_i = atan2 of p_i(t_n) − p_i(t_{n−1}), shape (N,) [rad].

    [resolved] A displacement shorter than `MIN_DISPLACEMENT` has no direction; the robot's
    true heading is used instead.
    """
    delta = np.asarray(positions) - np.asarray(prev_positions)
    moved = _norm(delta) >= MIN_DISPLACEMENT
    return np.where(moved, np.arctan2(delta[:, 1], delta[:, 0]), headings)


def commanded_speed(
    positions: np.ndarray, predicted_target: np.ndarray, target_speed: float, params: Params
) -> np.ndarray:
    """Eqs. 9-10: translational speed v_i(t_n), shape (N,) [m/s].

    `v = kf·|v_g| + (l_i − Dr)/(km·Dr)·kp·vmax` with `l_i = |ĝ − p_i(t_n)|`, limited to
    `[0, vmax]` ([resolved] the lower bound is SPEC's).
    """
    distance = _norm(np.asarray(predicted_target) - np.asarray(positions))
    p = params
    raw = p.kf * target_speed + (distance - p.Dr) / (p.km * p.Dr) * p.kp * p.vmax
    return np.minimum(np.maximum(raw, 0.0), p.vmax)


class Estimates(NamedTuple):
    """What every robot derives from a `GameState` before deciding (Eqs. 5-10, slots)."""

    predicted_target: np.ndarray  #: ĝ, Eq. 6, shape (2,) [m]
    target_speed: float  #: |v_g|, Eq. 5 [m/s]
    speed: np.ndarray  #: v_i(t_n), Eqs. 9-10, shape (N,) [m/s]
    route_direction: np.ndarray  #: Θ_i, Eq. 7, shape (N,) [rad]
    slots: np.ndarray  #: p'_i about ĝ ([resolved]), shape (N, 2) [m]


def estimate(state: GameState) -> Estimates:
    """Eqs. 5-10 and the formation slots about the predicted target, for one state."""
    p = state.params
    g_hat = predict_target(state.target, state.prev_target)
    v_g = target_velocity(state.target, state.prev_target, p.dt)
    target_speed = math.hypot(*v_g.tolist())
    heading = slot_heading(g_hat, state.target, state.target_heading)
    return Estimates(
        predicted_target=g_hat,
        target_speed=target_speed,
        speed=commanded_speed(state.positions, g_hat, target_speed, p),
        route_direction=route_directions(state.positions, state.prev_positions, state.headings),
        slots=formation_slots(g_hat, heading, state.formation_offsets),
    )


def predict_positions(state: GameState, estimates: Estimates | None = None) -> np.ndarray:
    """Eq. 11: each robot's position after one period for each action, shape (N, 3, 2) [m].

    The previous command (v_i(t_{n−1}), ω_i(t_{n−1})) acts for T0, then the new speed
    (Eq. 9) with ω_d for dt − T0; headings follow Eq. 7's route direction.
    """
    est = estimate(state) if estimates is None else estimates
    p = state.params
    a = est.route_direction + state.prev_omega * p.T0  # (N,)
    first = state.prev_v * p.T0  # (N,)
    tail = p.dt - p.T0
    b = a[:, None] + OMEGAS[None, :] * tail  # (N, 3)
    reach = (est.speed * tail)[:, None]
    x = (state.positions[:, 0] + first * np.cos(a))[:, None] + reach * np.cos(b)
    y = (state.positions[:, 1] + first * np.sin(a))[:, None] + reach * np.sin(b)
    return np.stack([x, y], axis=-1)


def team_centre(positions: np.ndarray) -> np.ndarray:
    """Eqs. 4 and 12: the mean of robot positions over the robot axis (-2), shape (..., 2)."""
    return positions.mean(axis=-2)


def slot_heading(anchor: np.ndarray, target: np.ndarray, fallback: float) -> float:
    """[resolved] Direction of `anchor − target` [rad], or `fallback` when they coincide."""
    dx, dy = (np.asarray(anchor) - np.asarray(target)).tolist()
    if math.hypot(dx, dy) < MIN_DISPLACEMENT:
        return float(fallback)
    return math.atan2(dy, dx)


def formation_slots(anchor: np.ndarray, heading: float, offsets: np.ndarray) -> np.ndarray:
    """[resolved] Desired slots p'_i = anchor + R(heading)·f_i, shape (N, 2) [m]."""
    c, s = np.cos(heading), np.sin(heading)
    return np.asarray(anchor) + np.asarray(offsets) @ np.array([[c, s], [-s, c]])


def polygon_formation(n_robots: int, radius: float = 0.78) -> np.ndarray:
    """[resolved] Default offsets: a regular N-gon around the target, robot 0 behind, (N, 2).

    `f_i = r·(cos(π + 2πi/N), sin(π + 2πi/N))` in the target's frame (x forward) [m].
    """
    angles = np.pi + 2.0 * np.pi * np.arange(n_robots) / n_robots
    return radius * np.stack([np.cos(angles), np.sin(angles)], axis=-1)


# --- Costs (Eqs. 13-18) ---------------------------------------------------------------------


@lru_cache(maxsize=None)
def _no_self(n: int, extra: int) -> np.ndarray:
    """(N, N + extra): +inf where column j is robot i itself, else 0 (excludes j = i)."""
    return np.where(np.eye(n, n + extra, dtype=bool), np.inf, 0.0)


def cost_terms(
    robots: np.ndarray,
    target: np.ndarray,
    obstacles: np.ndarray,
    slots: np.ndarray,
    iref3: np.ndarray,
) -> np.ndarray:
    """Eqs. 15-18: the four cost elements of every robot, for a batch of team configurations.

    Args:
        robots: robot positions, shape (K, N, 2): K configurations (joint actions) of N robots.
        target: the target point the costs refer to, shape (2,).
        obstacles: obstacle centres, shape (M, 2) (M may be 0).
        slots: desired formation slots p'_i, shape (N, 2).
        iref3: Iref3_i, shape (N,).

    Returns:
        Array of shape (K, N, 4) holding (I1, I2, I3, I4) for each configuration and robot:
        I1 = 1 / max(ε, min distance to other robots, obstacles and the target) (Eq. 15),
        I2 = |q_i − c| (Eq. 16), I3 = ||c − g| − Iref3_i| (Eq. 17), I4 = |q_i − p'_i| (Eq. 18).
    """
    k, n, _ = robots.shape
    m = obstacles.shape[0]
    centre = robots.mean(axis=1)  # Eq. 12, (K, 2)
    # distances from each robot to: every robot, every obstacle, the target, the centre
    points = np.empty((k, n + m + 2, 2))
    points[:, :n] = robots
    points[:, n : n + m] = obstacles
    points[:, n + m] = target
    points[:, n + m + 1] = centre
    dist = _norm(robots[:, :, None, :] - points[:, None, :, :])  # (K, N, N + M + 2)
    nearest = (dist[..., : n + m + 1] + _no_self(n, m + 1)).min(axis=-1)
    terms = np.empty((k, n, 4))
    np.divide(1.0, np.maximum(EPS_DISTANCE, nearest), out=terms[..., 0])
    terms[..., 1] = dist[..., n + m + 1]
    terms[..., 2] = np.abs(_norm(centre - target)[:, None] - iref3)
    terms[..., 3] = _norm(robots - slots)
    return terms


def weighted_cost(terms: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Eq. 14: I_i = Σ_k K_k,i · I_k,i, for terms (..., N, 4) and weights (N, 4) → (..., N)."""
    return np.einsum("...nk,nk->...n", terms, weights)


@lru_cache(maxsize=None)
def joint_actions(n_robots: int) -> np.ndarray:
    """All 3^N joint actions in C (lexicographic) order, shape (3^N, N), read-only."""
    grid = np.indices((N_ACTIONS,) * n_robots).reshape(n_robots, -1).T.copy()
    grid.flags.writeable = False
    return grid


def cost_tensor(state: GameState) -> np.ndarray:
    """Eqs. 13-18 over every joint action: C[i, d_1, …, d_N] = I_i(d), shape (N, 3, …, 3).

    Vectorised over the 3^N joint actions by separability: a distance between two robots
    depends only on their own two actions, a distance to an obstacle, the target or a slot on
    one action, and the team centre (Eq. 12) is a sum of per-robot terms. Each term is a
    small table broadcast over the (3,)*N grid; no loop runs over joint actions (the loops
    below are over robots and robot pairs). `cost_terms` states the same equations per
    configuration; the tests check both against plain loops.
    """
    n = state.n_robots
    if not 1 <= n <= MAX_TENSOR_ROBOTS:
        raise ValueError(
            f"cost_tensor supports 1..{MAX_TENSOR_ROBOTS} robots (3^N joint actions), got N={n}"
        )
    est = estimate(state)
    q = predict_positions(state, est)  # (N, 3, 2)
    g_hat = est.predicted_target
    grid = (N_ACTIONS,) * n
    rows = np.arange(n)[:, None]
    choice = joint_actions(n).T  # (N, 3^N): robot i's action in each joint action
    # per-(i, d_i) tables gathered onto the grid: robot i's own predicted position, its
    # nearest of target and obstacles (Eq. 15) and its distance to its slot (Eq. 18)
    qx, qy = q[rows, choice, 0], q[rows, choice, 1]  # (N, 3^N)
    static = _norm(q - g_hat)
    if state.obstacles.shape[0]:
        static = np.minimum(static, _norm(q[:, :, None, :] - state.obstacles).min(axis=-1))
    nearest = static[rows, choice].reshape((n,) + grid)
    # robot-robot distances depend on (d_i, d_j) only: one 3x3 table per pair (Eq. 15)
    pair = _norm(q[:, :, None, None, :] - q[None, None, :, :, :])  # (N, 3, N, 3)
    for i in range(n):
        for j in range(i + 1, n):
            shape = [1] * n
            shape[i] = shape[j] = N_ACTIONS
            table = pair[i, :, j, :].reshape(shape)
            np.minimum(nearest[i], table, out=nearest[i])
            np.minimum(nearest[j], table, out=nearest[j])
    cx, cy = qx.mean(axis=0), qy.mean(axis=0)  # Eq. 12, (3^N,)
    w = state.params.weights(n)[:, :, None]  # (N, 4, 1)
    i1 = 1.0 / np.maximum(EPS_DISTANCE, nearest.reshape(n, -1))  # Eq. 15
    i2 = np.hypot(qx - cx, qy - cy)  # Eq. 16
    i3 = np.abs(np.hypot(cx - g_hat[0], cy - g_hat[1]) - state.iref3[:, None])  # Eq. 17
    i4 = _norm(q - est.slots[:, None, :])[rows, choice]  # Eq. 18
    costs = w[:, 0] * i1 + w[:, 1] * i2 + w[:, 2] * i3 + w[:, 3] * i4  # Eq. 14
    return costs.reshape((n,) + grid)


def realised_slots(state: GameState) -> np.ndarray:
    """[resolved] Formation slots about the real target with its route heading, (N, 2) [m]."""
    return formation_slots(state.target, state.target_heading, state.formation_offsets)


def realised_cost_terms(state: GameState) -> np.ndarray:
    """[resolved] The four cost elements on the real positions (the reward's basis), (N, 4)."""
    terms = cost_terms(
        state.positions[None], state.target, state.obstacles, realised_slots(state), state.iref3
    )
    return terms[0]


def realised_costs(state: GameState) -> np.ndarray:
    """[resolved] I_i evaluated on the real state (reward_i = −I_i), shape (N,)."""
    return weighted_cost(realised_cost_terms(state), state.params.weights(state.n_robots))
