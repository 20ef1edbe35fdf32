"""Seeded random scenarios: routes with 1-3 turns and obstacles near, but not on, the route."""

from __future__ import annotations

import numpy as np

from ..model import formation_slots
from .base import ARENA_MARGIN, Route, Scenario, ScenarioFamily, arena_around


class RandomScenario(ScenarioFamily):
    """A new route and new obstacles at every reset.

    The route starts at the origin heading in a random direction and has `TURNS` turns of
    `TURN_DEG` degrees with legs of `LEG_LENGTH` metres. Obstacles lie `OBSTACLE_OFFSET` metres
    beside a random point of the route, at least `OBSTACLE_START` metres along it, at least
    `ROUTE_CLEARANCE` from any leg, `OBSTACLE_SPACING` apart and `START_CLEARANCE` from the
    robots' starting slots.
    """

    name = "random"
    default_obstacles = 2
    obstacle_range = (0, 32)

    TURNS = (1, 3)
    TURN_DEG = (20.0, 90.0)
    LEG_LENGTH = (2.0, 4.0)
    OBSTACLE_OFFSET = (0.5, 1.2)
    OBSTACLE_START = 1.5
    ROUTE_CLEARANCE = 0.5
    OBSTACLE_SPACING = 0.6
    START_CLEARANCE = 0.5

    #: Routes drawn at most per reset when the obstacles do not fit beside a short route.
    MAX_ROUTES = 1000
    #: Rejected draws in a row after which a route counts as full.
    GIVE_UP = 500

    def build(self, rng: np.random.Generator, n_obstacles: int, keep_clear: np.ndarray) -> Scenario:
        # A short route has room for about a dozen obstacles; when they do not fit, a new route
        # is drawn (from the same seeded stream), so every seed gives a scenario.
        for _ in range(self.MAX_ROUTES):
            route = self._route(rng)
            clear = formation_slots(route.waypoints[0], route.start_heading, keep_clear)
            obstacles = self._obstacles(rng, route, n_obstacles, clear)
            if obstacles is not None:
                return Scenario(self.name, route, obstacles,
                                arena_around(np.vstack([route.waypoints, obstacles, clear])))
        raise RuntimeError(  # pragma: no cover - odds far below 1e-100 for the accepted counts
            f"could not place {n_obstacles} obstacles beside {self.MAX_ROUTES} random routes"
        )

    def _route(self, rng: np.random.Generator) -> Route:
        n_turns = int(rng.integers(self.TURNS[0], self.TURNS[1] + 1))
        heading = float(rng.uniform(-np.pi, np.pi))
        points = [np.zeros(2)]
        for leg in range(n_turns + 1):
            if leg:
                side = rng.choice([-1.0, 1.0])  # drawn before the angle: the seeded stream's order
                heading += float(side * rng.uniform(np.radians(self.TURN_DEG[0]), np.radians(self.TURN_DEG[1])))
            length = float(rng.uniform(*self.LEG_LENGTH))
            points.append(points[-1] + length * np.array([np.cos(heading), np.sin(heading)]))
        return Route(np.array(points))

    def _obstacles(self, rng: np.random.Generator, route: Route, n_obstacles: int,
                   clear: np.ndarray) -> np.ndarray | None:
        """`n_obstacles` centres (M, 2) by rejection sampling, or None if they do not fit (no
        free place found in `GIVE_UP` draws in a row)."""
        obstacles: list[np.ndarray] = []
        misses = 0
        for _ in range(1000 * max(1, n_obstacles)):
            if len(obstacles) == n_obstacles:
                break
            if misses >= self.GIVE_UP:
                return None
            misses += 1
            s = rng.uniform(self.OBSTACLE_START, route.length)
            j = route.segment(s)
            direction = route.units[j]
            normal = np.array([-direction[1], direction[0]]) * rng.choice([-1.0, 1.0])
            point = route.waypoints[j] + (s - route.cumulative[j]) * direction + rng.uniform(*self.OBSTACLE_OFFSET) * normal
            if route.distance_to(point[None])[0] < self.ROUTE_CLEARANCE:
                continue
            if np.min(np.linalg.norm(clear - point, axis=1)) < self.START_CLEARANCE:
                continue
            if obstacles and np.min(np.linalg.norm(np.array(obstacles) - point, axis=1)) < self.OBSTACLE_SPACING:
                continue
            obstacles.append(point)
            misses = 0
        else:
            return None
        return np.array(obstacles).reshape(-1, 2)

    def extent(self) -> float:
        # every leg as long as it can be, obstacles as far beside it as they can be
        return (self.TURNS[1] + 1) * self.LEG_LENGTH[1] + self.OBSTACLE_OFFSET[1] + ARENA_MARGIN
