"""Observations: the layout, values worked out by hand, and the compiled builder against its
plain-loop definition (`observations_reference`)."""

import math

import numpy as np
import pytest

import gt_tracking_env
from gt_tracking_env.observations import observations_reference


def test_observation_layout_slices_and_values():
    env = gt_tracking_env.parallel_env(n_robots=3)
    layout = env.observation_layout
    sl = layout.slices
    assert sl["heading"].start == 0 and sl["obstacle_mask"].stop == layout.size
    assert layout.size == env.observation_space("robot_0").shape[0] == 13 + 2 * 2 + 3 * 4
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        obs, *_ = env.step({a: 2 for a in env.agents})
    s = env.game_state()
    for i, agent in enumerate(env.possible_agents):
        o = obs[agent]
        th = s.headings[i]
        rot = np.array([[math.cos(th), math.sin(th)], [-math.sin(th), math.cos(th)]])
        np.testing.assert_allclose(o[sl["heading"]], [math.cos(th), math.sin(th)], atol=1e-6)
        np.testing.assert_allclose(o[sl["target"]], rot @ (s.target - s.positions[i]), atol=1e-6)
        others = [j for j in range(3) if j != i]
        np.testing.assert_allclose(
            o[sl["robots"]], np.concatenate([rot @ (s.positions[j] - s.positions[i]) for j in others]), atol=1e-6
        )
        d = np.linalg.norm(s.obstacles - s.positions[i], axis=1)
        nearest = s.obstacles[np.argsort(d)[0]]
        np.testing.assert_allclose(o[sl["obstacles"]][:2], rot @ (nearest - s.positions[i]), atol=1e-5)
        np.testing.assert_array_equal(o[sl["obstacle_mask"]], [1, 1, 0, 0])  # 2 of K=4
        np.testing.assert_allclose(o[sl["prev_command"]], [s.prev_v[i] / 0.023, 1.0], atol=1e-6)
        assert o.dtype == np.float32


@pytest.mark.parametrize("n_robots, n_obstacles", [(1, 0), (4, 6), (5, 3)])
def test_observations_equal_their_definition(n_robots, n_obstacles):
    env = gt_tracking_env.parallel_env(scenario="random", n_robots=n_robots, n_obstacles=n_obstacles,
                                       init_noise=0.05, obs_obstacles=4)
    obs, _ = env.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(40):
        obs, *_ = env.step({a: int(rng.integers(3)) for a in env.agents})
    expected = observations_reference(env.game_state(), env.observation_layout)
    for i, agent in enumerate(env.possible_agents):
        np.testing.assert_allclose(obs[agent], expected[i], atol=2e-6)
        assert obs[agent].dtype == np.float32
