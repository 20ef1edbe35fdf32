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

from . import _kernels, model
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
    """All robots' observations at once, shape (N, layout.size), float32: the compiled form
    (`_kernels.fill_observations`) of `observations_reference`."""
    p = state.params
    est = state.estimates if estimates is None else estimates
    out = np.zeros((state.n_robots, layout.size), dtype=np.float32)
    _kernels.fill_observations(
        out, state.positions, state.headings, state.prev_v / p.vmax, state.prev_omega / OMEGA_MAX,
        est.speed / p.vmax, state.target, est.predicted_target, est.slots, state.obstacles, layout.n_obstacles,
    )
    return out


def observations_reference(state: GameState, layout: ObservationLayout) -> np.ndarray:
    """The definition of every robot's observation (the fields of `ObservationLayout`), as a
    plain loop, shape (N, layout.size), float32; `build_observations` is its compiled form."""
    p, est = state.params, state.estimates
    centre = model.team_centre(state.positions)
    out = np.zeros((state.n_robots, layout.size), dtype=np.float32)
    n_obstacles = len(state.obstacles)
    for i, own in enumerate(state.positions):
        th = state.headings[i]
        to_own_frame = np.array([[math.cos(th), math.sin(th)], [-math.sin(th), math.cos(th)]])  # R(−θ_i)
        nearest = sorted(range(n_obstacles), key=lambda o: (np.sum((state.obstacles[o] - own) ** 2), o))
        nearest = nearest[:layout.n_obstacles]
        points = [state.target, est.predicted_target, est.slots[i], centre]
        points += [state.positions[j] for j in range(state.n_robots) if j != i]
        points += [state.obstacles[o] for o in nearest]
        relative = [to_own_frame @ (point - own) for point in points]
        padding = layout.n_obstacles - len(nearest)
        out[i] = np.concatenate([
            [math.cos(th), math.sin(th)],  # heading
            [state.prev_v[i] / p.vmax, state.prev_omega[i] / OMEGA_MAX],  # prev_command
            [est.speed[i] / p.vmax],  # speed
            *relative, np.zeros(2 * padding),  # target ... obstacles
            np.ones(len(nearest)), np.zeros(padding),  # obstacle_mask
        ])
    return out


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
