"""The scenario contract: a `Route`, the `Scenario` it belongs to, and `ScenarioFamily`, the small
base class one file fills to add a family of scenarios (see `paper.py`, `random_routes.py`).

Scenario data only: no physics, no API.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..model import formation_slots
from ..params import Params

#: Space between the scenario's content and the arena walls [m].
ARENA_MARGIN = 2.0


class Route:
    """The target's polyline route and its geometry, computed once: legs, lengths, leg headings.

    Args:
        waypoints: shape (P, 2), P >= 2, consecutive points distinct [m].
    """

    def __init__(self, waypoints: np.ndarray) -> None:
        points = np.array(waypoints, dtype=float)
        if points.ndim != 2 or points.shape[0] < 2 or points.shape[1] != 2 or not np.all(np.isfinite(points)):
            raise ValueError(f"route waypoints must be a finite array of shape (P, 2) with P >= 2, got {points.shape}")
        points.flags.writeable = False
        self.waypoints = points
        legs = np.diff(points, axis=0)
        self.segment_lengths = np.linalg.norm(legs, axis=1)
        if np.any(self.segment_lengths <= 0):
            raise ValueError("route waypoints must be distinct consecutive points")
        self.cumulative = np.concatenate([[0.0], np.cumsum(self.segment_lengths)])
        self.length = float(self.cumulative[-1])
        #: Direction of each leg [rad].
        self.leg_headings = np.arctan2(legs[:, 1], legs[:, 0])
        #: Unit vector along each leg, shape (P − 1, 2).
        self.units = legs / self.segment_lengths[:, None]

    @property
    def start_heading(self) -> float:
        """Direction of the first leg [rad]."""
        return float(self.leg_headings[0])

    def segment(self, s: float) -> int:
        """Index of the leg holding arc length s (clamped to the route)."""
        j = int(np.searchsorted(self.cumulative, s, side="right")) - 1
        return min(max(j, 0), len(self.segment_lengths) - 1)

    def point(self, s: float) -> np.ndarray:
        """Position at arc length s (clamped to the route), shape (2,) [m]."""
        s = min(max(s, 0.0), self.length)
        j = self.segment(s)
        t = (s - self.cumulative[j]) / self.segment_lengths[j]
        return self.waypoints[j] + t * (self.waypoints[j + 1] - self.waypoints[j])

    def distance_to(self, points: np.ndarray) -> np.ndarray:
        """Distance of each point (K, 2) to the polyline, shape (K,) [m]."""
        a, ab = self.waypoints[:-1], np.diff(self.waypoints, axis=0)
        t = np.einsum("ksd,sd->ks", points[:, None, :] - a[None], ab) / np.einsum("sd,sd->s", ab, ab)
        closest = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
        return np.linalg.norm(points[:, None, :] - closest, axis=-1).min(axis=1)


@dataclass(frozen=True, eq=False)
class Scenario:
    """A target route, static obstacles and the walled arena around them.

    Attributes:
        name: the scenario family's name.
        route: the target's `Route` (an array of waypoints (P, 2) is converted).
        obstacles: obstacle centres, shape (M, 2) [m].
        arena: (x_min, y_min, x_max, y_max) of the walls [m].
    """

    name: str
    route: Route
    obstacles: np.ndarray
    arena: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        if not isinstance(self.route, Route):
            object.__setattr__(self, "route", Route(self.route))
        obstacles = np.array(self.obstacles, dtype=float).reshape(-1, 2)
        obstacles.flags.writeable = False
        object.__setattr__(self, "obstacles", obstacles)
        object.__setattr__(self, "arena", tuple(float(x) for x in self.arena))

    @property
    def waypoints(self) -> np.ndarray:
        return self.route.waypoints

    @property
    def start_heading(self) -> float:
        return self.route.start_heading

    @property
    def route_length(self) -> float:
        return self.route.length


def arena_around(points: np.ndarray, margin: float = ARENA_MARGIN) -> tuple[float, float, float, float]:
    """The axis-aligned box `margin` metres around the points (K, 2)."""
    lo = points.min(axis=0) - margin
    hi = points.max(axis=0) + margin
    return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


class ScenarioFamily(ABC):
    """What a family of scenarios provides to the env (one subclass per file, registered in
    `gt_tracking_env.scenarios.SCENARIOS`).

    Class attributes:
        name: the `scenario=` config value.
        default_obstacles: the obstacle count when the config gives none.
        obstacle_range: (min, max) obstacle counts the family can place; the env refuses
            others at construction.
    """

    name: ClassVar[str]
    default_obstacles: ClassVar[int]
    obstacle_range: ClassVar[tuple[int, int]]

    @abstractmethod
    def build(self, rng: np.random.Generator, n_obstacles: int, keep_clear: np.ndarray) -> Scenario:
        """One episode's scenario, drawn from `rng` (seeded by the env's `reset`).

        Args:
            rng: the env's random generator.
            n_obstacles: obstacles to place, within `obstacle_range`.
            keep_clear: the robots' formation offsets (N, 2) about the route's start (in the
                start frame): obstacles must leave these starting slots free.
        """

    @abstractmethod
    def extent(self) -> float:
        """The largest |coordinate| [m] any scenario of the family can have, arena walls
        included: the observation bounds are derived from it."""


def initial_poses(
    scenario: Scenario,
    offsets: np.ndarray,
    params: Params,
    rng: np.random.Generator,
    init_noise: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Robots start in their formation slots about the target's start, facing along the route.

    Positions are jittered by uniform noise in [−init_noise, init_noise] per coordinate [m],
    resampled until no robot touches another robot, the target or an obstacle.

    Returns:
        positions (N, 2) [m] and headings (N,) [rad].
    """
    heading = scenario.start_heading
    slots = formation_slots(scenario.waypoints[0], heading, offsets)
    n = slots.shape[0]
    others = np.vstack([scenario.waypoints[:1], scenario.obstacles])
    others_r = np.concatenate([[params.Dr], np.full(len(scenario.obstacles), params.obstacle_radius)])
    for _ in range(200):
        jitter = rng.uniform(-init_noise, init_noise, size=(n, 2)) if init_noise > 0 else 0.0
        positions = slots + jitter
        gap_others = np.linalg.norm(positions[:, None] - others[None], axis=-1) - others_r - params.Dr
        pair = np.linalg.norm(positions[:, None] - positions[None], axis=-1) + np.eye(n) * 1e9
        if gap_others.min() > 1e-3 and pair.min() > 2 * params.Dr + 1e-3:
            return positions, np.full(n, heading)
        if init_noise == 0:
            break
    raise ValueError(
        f"the formation (offsets {np.round(offsets, 3).tolist()}) with init_noise={init_noise!r} "
        f"puts robots in contact with each other, the target or an obstacle at the start; "
        f"expected slots at least 2*Dr apart and clear of the target and obstacles"
    )
