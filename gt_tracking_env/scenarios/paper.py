"""The paper's scenario, as docs/model.md reconstructs it (the paper's figures are not available)."""

from __future__ import annotations

import numpy as np

from .base import Scenario, ScenarioFamily, arena_around

#: The target's route: the paper's turn point is (6.8, 3.8) [m].
ROUTE = np.array([[1.0, 1.0], [6.8, 3.8], [7.6, 6.6]])
#: 1.0 m left of the first leg, 45 % along it; 1.0 m right of the second leg, 0.9 m after the turn.
OBSTACLES = np.array([[3.18, 3.16], [8.01, 4.39]])


class PaperScenario(ScenarioFamily):
    """Route (1, 1) → (6.8, 3.8) → (7.6, 6.6) with two obstacles beside the legs; the same
    scenario at every reset (the seed only jitters the start, through `init_noise`)."""

    name = "paper"
    default_obstacles = 2
    obstacle_range = (2, 2)

    def build(self, rng: np.random.Generator, n_obstacles: int, keep_clear: np.ndarray) -> Scenario:
        return Scenario(self.name, ROUTE, OBSTACLES, arena_around(np.vstack([ROUTE, OBSTACLES])))

    def extent(self) -> float:
        return max(abs(c) for c in arena_around(np.vstack([ROUTE, OBSTACLES])))
