"""Scenario data: the target's route, the obstacles and the arena (no physics, no API).

`paper_scenario` is SPEC's reconstruction of the paper's simulation; `random_scenario` draws
seeded routes with 1-3 turns and obstacles near, but not on, the route.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import formation_slots
from .params import Params

#: Space between the scenario's content and the arena walls [m].
ARENA_MARGIN = 2.0
#: Smallest clearance between an obstacle's centre and the target's route [m].
ROUTE_CLEARANCE = 0.5


@dataclass(frozen=True, eq=False)
class Scenario:
    """A target route, static obstacles and the walled arena around them.

    Attributes:
        name: scenario family ("paper" or "random").
        route: polyline waypoints of the target, shape (P, 2), P >= 2 [m].
        obstacles: obstacle centres, shape (M, 2) [m].
        arena: (x_min, y_min, x_max, y_max) of the walls [m].
    """

    name: str
    route: np.ndarray
    obstacles: np.ndarray
    arena: tuple[float, float, float, float]

    @property
    def start_heading(self) -> float:
        d = self.route[1] - self.route[0]
        return float(np.arctan2(d[1], d[0]))

    @property
    def route_length(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.route, axis=0), axis=1)))


def _arena_around(points: np.ndarray, margin: float = ARENA_MARGIN) -> tuple[float, float, float, float]:
    lo = points.min(axis=0) - margin
    hi = points.max(axis=0) + margin
    return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


PAPER_ROUTE = np.array([[1.0, 1.0], [6.8, 3.8], [7.6, 6.6]])
PAPER_OBSTACLES = np.array([[3.18, 3.16], [8.01, 4.39]])


def paper_scenario() -> Scenario:
    """SPEC's reconstruction: route (1,1) → (6.8,3.8) → (7.6,6.6), obstacles beside the legs."""
    points = np.vstack([PAPER_ROUTE, PAPER_OBSTACLES])
    return Scenario("paper", PAPER_ROUTE.copy(), PAPER_OBSTACLES.copy(), _arena_around(points))


def distance_to_route(points: np.ndarray, route: np.ndarray) -> np.ndarray:
    """Distance of each point (K, 2) to the polyline `route` (P, 2), shape (K,) [m]."""
    a, b = route[:-1], route[1:]  # (S, 2)
    ab = b - a
    t = np.einsum("ksd,sd->ks", points[:, None, :] - a[None], ab) / np.einsum("sd,sd->s", ab, ab)
    t = np.clip(t, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=-1).min(axis=1)


def random_scenario(
    rng: np.random.Generator,
    n_obstacles: int = 2,
    keep_clear: np.ndarray | None = None,
) -> Scenario:
    """A seeded random scenario.

    The route starts at the origin heading in a random direction and has 1-3 turns of
    20°-90° with legs of 2-4 m. Obstacles lie 0.5-1.2 m beside a random point of the route,
    at least 1.5 m along it, at least `ROUTE_CLEARANCE` from any leg and 0.6 m apart.

    Args:
        rng: the random generator (seeded by the env's `reset`).
        n_obstacles: number of obstacles M (>= 0).
        keep_clear: optional offsets (N, 2) from the start point (in the start frame) that
            obstacles must stay 0.5 m away from, such as the robots' starting slots.
    """
    n_turns = int(rng.integers(1, 4))
    heading = float(rng.uniform(-np.pi, np.pi))
    points = [np.zeros(2)]
    for leg in range(n_turns + 1):
        if leg:
            heading += float(rng.choice([-1.0, 1.0]) * rng.uniform(np.radians(20), np.radians(90)))
        length = float(rng.uniform(2.0, 4.0))
        points.append(points[-1] + length * np.array([np.cos(heading), np.sin(heading)]))
    route = np.array(points)
    start_heading = float(np.arctan2(*(route[1] - route[0])[::-1]))
    clear = (
        formation_slots(route[0], start_heading, keep_clear) if keep_clear is not None else route[:1]
    )
    seg = np.linalg.norm(np.diff(route, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    obstacles: list[np.ndarray] = []
    for _ in range(1000 * max(1, n_obstacles)):
        if len(obstacles) == n_obstacles:
            break
        s = rng.uniform(1.5, cum[-1])
        j = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
        direction = (route[j + 1] - route[j]) / seg[j]
        normal = np.array([-direction[1], direction[0]]) * rng.choice([-1.0, 1.0])
        point = route[j] + (s - cum[j]) * direction + rng.uniform(0.5, 1.2) * normal
        if distance_to_route(point[None], route)[0] < ROUTE_CLEARANCE:
            continue
        if np.min(np.linalg.norm(clear - point, axis=1)) < 0.5:
            continue
        if obstacles and np.min(np.linalg.norm(np.array(obstacles) - point, axis=1)) < 0.6:
            continue
        obstacles.append(point)
    else:  # pragma: no cover - reached only if the geometry above is changed
        raise RuntimeError(f"could not place {n_obstacles} obstacles beside the route")
    obstacle_array = np.array(obstacles).reshape(-1, 2)
    return Scenario(
        "random", route, obstacle_array, _arena_around(np.vstack([route, obstacle_array, clear]))
    )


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
    slots = formation_slots(scenario.route[0], heading, offsets)
    n = slots.shape[0]
    others = np.vstack([scenario.route[:1], scenario.obstacles])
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
