"""Egocentric observations and the global state vector, with their layouts and bounds.

Every vector in an observation is expressed in the observing robot's own frame (x along its
true heading), in metres; speeds and turn rates are normalised by `vmax` and π/6.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from gymnasium import spaces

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
    n = state.n_robots
    p = state.params
    est = state.estimates if estimates is None else estimates
    k = min(layout.n_obstacles, len(state.obstacles))
    # Points as complex numbers x + iy: the rotation into robot i's frame is one product with
    # exp(−iθ_i), and a complex array viewed as floats is already the (x, y, x, y, …) layout.
    pos = model.as_complex(state.positions)
    points = np.empty((n, 3 + n + layout.n_obstacles), dtype=complex)
    points[:, 0] = model.as_complex(state.target)
    points[:, 1] = model.as_complex(est.predicted_target)
    points[:, 2] = model.as_complex(est.slots)
    points[:, 3] = pos.sum() / n  # team centre, Eq. 4
    points[:, 4 : 3 + n] = pos[_others_index(n)]
    points[:, 3 + n :] = pos[:, None]  # padding: relative vector 0
    if k:
        obstacles = model.as_complex(state.obstacles)
        diff = obstacles[None, :] - pos[:, None]  # (N, M)
        order = np.argsort(diff.real**2 + diff.imag**2, axis=1, kind="stable")[:, :k]
        points[:, 3 + n : 3 + n + k] = obstacles[order]
    facing = np.exp(1j * state.headings)  # cos θ_i + i sin θ_i
    ego = (points - pos[:, None]) * facing.conj()[:, None]

    out = np.zeros((n, layout.size), dtype=np.float32)
    sl = layout.slices
    out[:, 0:2] = facing.view(float).reshape(n, 2)
    out[:, 2] = state.prev_v / p.vmax
    out[:, 3] = state.prev_omega / OMEGA_MAX
    out[:, 4] = est.speed / p.vmax
    out[:, sl["target"].start : sl["obstacles"].stop] = ego.view(float).reshape(n, -1)
    out[:, sl["obstacle_mask"].start : sl["obstacle_mask"].start + k] = 1.0
    return out


_OTHERS: dict[int, np.ndarray] = {}


def _others_index(n: int) -> np.ndarray:
    """Index array (N, N−1): row i lists every robot but i, in index order."""
    if n not in _OTHERS:
        _OTHERS[n] = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.intp).reshape(n, n - 1)
    return _OTHERS[n]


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
