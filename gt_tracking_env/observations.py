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

    Fields in order (sizes for N robots, R observed other robots — N − 1, or k with
    `k_robots` — and K observed obstacles):
      heading (2): cos θ_i, sin θ_i of the robot's true heading in the world frame.
      prev_command (2): v_i(t_{n−1})/vmax, ω_i(t_{n−1})/(π/6).
      speed (1): v_i(t_n)/vmax, the speed Eq. 9 commands this step (not chosen by the agent).
      target (2): g(t_n) − p_i, egocentric [m].
      predicted_target (2): ĝ − p_i (Eq. 6), egocentric [m].
      slot (2): p'_i − p_i, the robot's formation slot about ĝ, egocentric [m].
      team_centre (2): c − p_i (Eq. 4), egocentric [m].
      robots (2·R): p_j − p_i for the other robots, egocentric [m]: all N − 1 in index order,
        or (`k_robots` = k) the k nearest, nearest first (ties: lower index), zeros where the
        team has fewer than k others.
      robot_headings (2·R, with `robot_state`): cos, sin of θ_j − θ_i, each observed robot's
        heading in the observer's frame — what Eq. 7's fallback and the leader rule read.
      robot_commands (2·R, with `robot_state`): v_j(t_{n−1})/vmax, ω_j(t_{n−1})/(π/6), each
        observed robot's previous command — what Eqs. 5-8 predict its next position from.
      robot_mask (R, with `k_robots`): 1 for a real robot in that place, 0 for padding.
      obstacles (2·K): o_k − p_i for the K nearest obstacles, nearest first, egocentric [m];
        zeros where the scenario has fewer than K obstacles.
      obstacle_mask (K): 1 for a real obstacle in that place, 0 for padding.

    The default (`k_robots` None, `robot_state` False) is the layout every shipped model was
    trained on; with `k_robots` the size no longer depends on N, so one policy acts at any N.
    """

    n_robots: int
    n_obstacles: int
    k_robots: int | None = None
    robot_state: bool = False

    @property
    def robot_places(self) -> int:
        """R, the places for other robots."""
        return self.n_robots - 1 if self.k_robots is None else self.k_robots

    def sizes(self) -> dict[str, int]:
        r = self.robot_places
        out = {
            "heading": 2,
            "prev_command": 2,
            "speed": 1,
            "target": 2,
            "predicted_target": 2,
            "slot": 2,
            "team_centre": 2,
            "robots": 2 * r,
        }
        if self.robot_state:
            out["robot_headings"] = 2 * r
            out["robot_commands"] = 2 * r
        if self.k_robots is not None:
            out["robot_mask"] = r
        out["obstacles"] = 2 * self.n_obstacles
        out["obstacle_mask"] = self.n_obstacles
        return out

    def fields(self) -> np.ndarray:
        """The layout as the compiled observation kernels take it: (K obstacles, k robots or −1
        for every other robot in index order, 1 with `robot_state`), int64."""
        return np.array([self.n_obstacles, -1 if self.k_robots is None else self.k_robots, int(self.robot_state)],
                        dtype=np.int64)

    def space(self, distance_bound: float) -> spaces.Box:
        """The Box with [−1, 1] for unit quantities, [0, 1] for speeds and masks and
        ±`distance_bound` [m] for relative positions."""
        low = np.full(self.size, -distance_bound, dtype=np.float32)
        high = np.full(self.size, distance_bound, dtype=np.float32)
        s = self.slices
        low[s["heading"]], high[s["heading"]] = -1.0, 1.0
        low[s["prev_command"]] = (0.0, -1.0)
        high[s["prev_command"]] = (1.0, 1.0)
        if self.robot_state:
            low[s["robot_headings"]], high[s["robot_headings"]] = -1.0, 1.0
            low[s["robot_commands"]] = np.tile([0.0, -1.0], self.robot_places)
            high[s["robot_commands"]] = 1.0
        for name in ("speed", "robot_mask", "obstacle_mask"):
            if name in s:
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
        est.speed / p.vmax, state.target, est.predicted_target, est.slots, state.obstacles, layout.fields(),
    )
    return out


def observations_reference(state: GameState, layout: ObservationLayout) -> np.ndarray:
    """The definition of every robot's observation (the fields of `ObservationLayout`), as a
    plain loop, shape (N, layout.size), float32; `build_observations` is its compiled form."""
    p, est = state.params, state.estimates
    centre = model.team_centre(state.positions)
    out = np.zeros((state.n_robots, layout.size), dtype=np.float32)
    n_obstacles = len(state.obstacles)
    r = layout.robot_places
    for i, own in enumerate(state.positions):
        th = state.headings[i]
        to_own_frame = np.array([[math.cos(th), math.sin(th)], [-math.sin(th), math.cos(th)]])  # R(−θ_i)
        nearest = sorted(range(n_obstacles), key=lambda o: (np.sum((state.obstacles[o] - own) ** 2), o))
        nearest = nearest[:layout.n_obstacles]
        others = [j for j in range(state.n_robots) if j != i]
        if layout.k_robots is not None:
            others = sorted(others, key=lambda j: (np.sum((state.positions[j] - own) ** 2), j))[:layout.k_robots]
        padding = r - len(others)
        parts = [
            [math.cos(th), math.sin(th)],  # heading
            [state.prev_v[i] / p.vmax, state.prev_omega[i] / OMEGA_MAX],  # prev_command
            [est.speed[i] / p.vmax],  # speed
            *(to_own_frame @ (point - own) for point in (state.target, est.predicted_target, est.slots[i], centre)),
            *(to_own_frame @ (state.positions[j] - own) for j in others), np.zeros(2 * padding),  # robots
        ]
        if layout.robot_state:
            c, s = math.cos(th), math.sin(th)
            for j in others:  # robot_headings: (cos, sin) of θ_j − θ_i
                cj, sj = math.cos(state.headings[j]), math.sin(state.headings[j])
                parts.append([c * cj + s * sj, c * sj - s * cj])
            parts.append(np.zeros(2 * padding))
            parts += [[state.prev_v[j] / p.vmax, state.prev_omega[j] / OMEGA_MAX] for j in others]  # robot_commands
            parts.append(np.zeros(2 * padding))
        if layout.k_robots is not None:
            parts += [np.ones(len(others)), np.zeros(padding)]  # robot_mask
        obstacle_padding = layout.n_obstacles - len(nearest)
        parts += [to_own_frame @ (state.obstacles[o] - own) for o in nearest]  # obstacles
        parts += [np.zeros(2 * obstacle_padding), np.ones(len(nearest)), np.zeros(obstacle_padding)]  # + mask
        out[i] = np.concatenate([np.asarray(x, dtype=float).ravel() for x in parts])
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
