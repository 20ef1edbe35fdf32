"""Egocentric observations and the global state vector, with their layouts and bounds.

Every vector in an observation is expressed in the observing robot's own frame (x along its
true heading), in metres; speeds and turn rates are normalised by `vmax` and π/6.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from gymnasium import spaces
from numba import njit

from . import model
from .model import GameState

OMEGA_MAX = float(model.OMEGAS.max())


class _Layout:
    """A flat vector made of named, fixed-size fields (`sizes()` in order)."""

    def sizes(self) -> dict[str, int]:
        raise NotImplementedError

    @cached_property
    def slices(self) -> dict[str, slice]:
        out, start = {}, 0
        for name, size in self.sizes().items():
            out[name] = slice(start, start + size)
            start += size
        return out

    @cached_property
    def size(self) -> int:
        return sum(self.sizes().values())


@dataclass(frozen=True)
class ObservationLayout(_Layout):
    """Named slices into one robot's observation vector.

    Fields in order (sizes for N robots and K observed obstacles):
      heading (2): cos θ_i, sin θ_i of the robot's true heading in the world frame.
      prev_command (2): v_i(t_{n−1})/vmax, ω_i(t_{n−1})/(π/6).
      speed (1): v_i(t_n)/vmax, the speed Eq. 9 commands this step (not chosen by the agent).
      target (2): g(t_n) − p_i, egocentric [m].
      predicted_target (2): ĝ − p_i (Eq. 6), egocentric [m].
      slot (2): p'_i − p_i, the robot's formation slot about ĝ, egocentric [m].
      team_centre (2): c − p_i (Eq. 4), egocentric [m].
      robots (2·(N−1)): p_j − p_i for the other robots in index order, egocentric [m].
      obstacles (2·K): o_k − p_i for the K nearest obstacles, nearest first, egocentric [m];
        zeros where the scenario has fewer than K obstacles.
      obstacle_mask (K): 1 for a real obstacle in that place, 0 for padding.
    """

    n_robots: int
    n_obstacles: int

    def sizes(self) -> dict[str, int]:
        return {
            "heading": 2,
            "prev_command": 2,
            "speed": 1,
            "target": 2,
            "predicted_target": 2,
            "slot": 2,
            "team_centre": 2,
            "robots": 2 * (self.n_robots - 1),
            "obstacles": 2 * self.n_obstacles,
            "obstacle_mask": self.n_obstacles,
        }

    def space(self, distance_bound: float) -> spaces.Box:
        """The Box with [−1, 1] for unit quantities, [0, 1] for speeds and the mask and
        ±`distance_bound` [m] for relative positions."""
        low = np.full(self.size, -distance_bound, dtype=np.float32)
        high = np.full(self.size, distance_bound, dtype=np.float32)
        s = self.slices
        low[s["heading"]], high[s["heading"]] = -1.0, 1.0
        low[s["prev_command"]] = (0.0, -1.0)
        high[s["prev_command"]] = (1.0, 1.0)
        for name in ("speed", "obstacle_mask"):
            low[s[name]], high[s[name]] = 0.0, 1.0
        return spaces.Box(low, high, dtype=np.float32)


def build_observations(
    state: GameState, layout: ObservationLayout, estimates: model.Estimates | None = None
) -> np.ndarray:
    """All robots' observations at once, shape (N, layout.size), float32."""
    p = state.params
    est = state.estimates if estimates is None else estimates
    out = np.zeros((state.n_robots, layout.size), dtype=np.float32)
    _fill_observations(
        out, state.positions, state.headings, state.prev_v / p.vmax, state.prev_omega / OMEGA_MAX,
        est.speed / p.vmax, state.target, est.predicted_target, est.slots, state.obstacles, layout.n_obstacles,
    )
    return out


@njit(cache=True, nogil=True)
def _fill_observations(
    out: np.ndarray, positions: np.ndarray, headings: np.ndarray, prev_v: np.ndarray, prev_omega: np.ndarray,
    speed: np.ndarray, target: np.ndarray, g_hat: np.ndarray, slots: np.ndarray, obstacles: np.ndarray,
    k_obstacles: int,
) -> None:  # pragma: no cover - compiled; checked against plain loops in the tests
    """Writes `ObservationLayout`'s fields row by row (compiled: with numpy, this small
    gather-and-rotate costs ~30 array operations per step). Speeds come normalised."""
    n = positions.shape[0]
    m = obstacles.shape[0]
    k = min(k_obstacles, m)
    cx, cy = 0.0, 0.0
    for j in range(n):
        cx += positions[j, 0]
        cy += positions[j, 1]
    cx, cy = cx / n, cy / n  # team centre, Eq. 4
    taken = np.zeros(m, dtype=np.bool_)
    for i in range(n):
        px, py = positions[i, 0], positions[i, 1]
        c, s = math.cos(headings[i]), math.sin(headings[i])
        row = out[i]
        row[0], row[1], row[2], row[3], row[4] = c, s, prev_v[i], prev_omega[i], speed[i]
        col = 5

        def put(x: float, y: float, col: int) -> int:  # rotation by −θ_i into the robot's frame
            row[col] = c * (x - px) + s * (y - py)
            row[col + 1] = c * (y - py) - s * (x - px)
            return col + 2

        col = put(target[0], target[1], col)
        col = put(g_hat[0], g_hat[1], col)
        col = put(slots[i, 0], slots[i, 1], col)
        col = put(cx, cy, col)
        for j in range(n):
            if j != i:
                col = put(positions[j, 0], positions[j, 1], col)
        taken[:] = False
        for t in range(k):  # the k nearest obstacles, nearest first (ties: lower index)
            best, best_d = -1, math.inf
            for o in range(m):
                d = (obstacles[o, 0] - px) ** 2 + (obstacles[o, 1] - py) ** 2
                if not taken[o] and d < best_d:
                    best, best_d = o, d
            taken[best] = True
            put(obstacles[best, 0], obstacles[best, 1], col + 2 * t)
            row[col + 2 * k_obstacles + t] = 1.0  # obstacle_mask


@dataclass(frozen=True)
class StateLayout(_Layout):
    """Named slices into the global state vector (for centralised critics).

    Fields: positions (2N) [m], headings (2N: cos, sin), prev_v (N, /vmax),
    prev_omega (N, /(π/6)), target (2) [m], prev_target (2) [m], target_heading (2: cos, sin),
    obstacles (2M) [m, world frame]; M is the scenario's obstacle count.
    """

    n_robots: int
    n_obstacles: int

    def sizes(self) -> dict[str, int]:
        n = self.n_robots
        return {
            "positions": 2 * n,
            "headings": 2 * n,
            "prev_v": n,
            "prev_omega": n,
            "target": 2,
            "prev_target": 2,
            "target_heading": 2,
            "obstacles": 2 * self.n_obstacles,
        }

    def space(self, coordinate_bound: float) -> spaces.Box:
        low = np.full(self.size, -coordinate_bound, dtype=np.float32)
        high = np.full(self.size, coordinate_bound, dtype=np.float32)
        s = self.slices
        for name in ("headings", "prev_omega", "target_heading"):
            low[s[name]], high[s[name]] = -1.0, 1.0
        low[s["prev_v"]], high[s["prev_v"]] = 0.0, 1.0
        return spaces.Box(low, high, dtype=np.float32)


def build_state(state: GameState) -> np.ndarray:
    """The global state vector, shape (StateLayout.size,), float32."""
    p = state.params
    h = state.headings
    parts = [
        state.positions.ravel(),
        np.stack([np.cos(h), np.sin(h)], axis=1).ravel(),
        state.prev_v / p.vmax,
        state.prev_omega / OMEGA_MAX,
        state.target,
        state.prev_target,
        [np.cos(state.target_heading), np.sin(state.target_heading)],
        state.obstacles.ravel(),
    ]
    return np.concatenate(parts).astype(np.float32)
