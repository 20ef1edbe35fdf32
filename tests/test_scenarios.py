"""Scenario families: the registry, route geometry, the random family's limits, start poses."""

import math

import numpy as np
import pytest

import gt_tracking_env
from gt_tracking_env.model import polygon_formation
from gt_tracking_env.params import Params
from gt_tracking_env.scenarios import SCENARIOS, Route, Scenario, initial_poses, scenario_family


def test_registry_holds_the_families_the_env_accepts():
    assert list(SCENARIOS) == ["paper", "random"]
    for name in SCENARIOS:
        env = gt_tracking_env.parallel_env(scenario=name)
        env.reset(seed=0)
        assert env.scenario.name == name
    with pytest.raises(ValueError, match=r"scenario must be one of \['paper', 'random'\], got 'maze'"):
        scenario_family("maze")


def test_route_geometry():
    route = Route(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 6.0]]))
    assert route.length == pytest.approx(7.0)
    assert route.start_heading == pytest.approx(math.atan2(4, 3))
    assert route.point(5.0) == pytest.approx([3.0, 4.0])
    assert route.point(6.0) == pytest.approx([3.0, 5.0])
    assert route.point(99.0) == pytest.approx([3.0, 6.0])  # clamped
    assert route.distance_to(np.array([[3.0, 0.0]])) == pytest.approx([12 / 5])
    with pytest.raises(ValueError, match="distinct"):
        Route(np.array([[0.0, 0.0], [0.0, 0.0]]))


@pytest.mark.parametrize("seed", range(20))
def test_random_scenarios_stay_within_the_family_extent(seed):
    family = scenario_family("random")
    rng = np.random.default_rng(seed)
    for _ in range(10):
        s = family.build(rng, 6, polygon_formation(3))
        assert max(abs(c) for c in s.arena) <= family.extent() + 0.78 + 1e-9  # + the starting slots
        assert len(s.obstacles) == 6
        assert family.TURNS[0] + 2 <= len(s.waypoints) <= family.TURNS[1] + 2


def test_formation_in_contact_and_noise_too_large_are_explained():
    with pytest.raises(ValueError, match=r"formation offsets.*2\*Dr"):
        gt_tracking_env.parallel_env(formation=0.15)
    offsets = polygon_formation(3)
    blocked = Scenario("test", np.array([[0.0, 0.0], [1.0, 0.0]]), offsets[:1] + [0.05, 0.0], (-5, -5, 5, 5))
    with pytest.raises(ValueError, match=r"init_noise=0.01.*obstacle"):
        initial_poses(blocked, offsets, Params(), np.random.default_rng(0), 0.01)




def test_a_new_family_is_one_class_and_one_registry_line():
    # the README's "Extending" example, verbatim in substance
    from gt_tracking_env.scenarios import ScenarioFamily, arena_around, register

    class CircleScenario(ScenarioFamily):
        name, default_obstacles, obstacle_range = "circle", 0, (0, 0)

        def build(self, rng, n_obstacles, keep_clear):
            angles = np.linspace(0, 2 * np.pi, 13)
            route = 3.0 * np.stack([np.cos(angles), np.sin(angles)], axis=1)
            return Scenario(self.name, route, np.zeros((0, 2)), arena_around(route))

        def extent(self):
            return 3.0 + 2.0

    bound = gt_tracking_env.parallel_env().coordinate_bound
    register(CircleScenario())
    try:
        env = gt_tracking_env.parallel_env(scenario="circle", n_robots=4)
        assert env.coordinate_bound == bound  # within the existing families' extent
        obs, _ = env.reset(seed=0)
        steps = 0
        while env.agents and steps < 200:
            obs, *_ = env.step({a: 1 for a in env.agents})
            steps += 1
        assert env.scenario.name == "circle" and env.n_obstacles == 0
        with pytest.raises(ValueError, match="already registered"):
            register(CircleScenario())
    finally:
        del SCENARIOS["circle"]
