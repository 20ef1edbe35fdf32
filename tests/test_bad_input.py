"""Bad input raises a clear exception naming the bad value and what was expected."""

import math

import numpy as np
import pytest

import gt_tracking_env
from gt_tracking_env.params import Params


@pytest.fixture
def env():
    e = gt_tracking_env.parallel_env()
    e.reset(seed=0)
    return e


def good(env):
    return {a: 1 for a in env.agents}


@pytest.mark.parametrize("bad", [5, -1, 3, 1.5, 1.0, None, float("nan"), "1", True, np.float64(1.0), [1]])
def test_bad_action_values(env, bad):
    acts = good(env)
    acts["robot_1"] = bad
    with pytest.raises(ValueError, match=r"robot_1.*\{0, 1, 2\}") as err:
        env.step(acts)
    assert repr(bad)[:3] in str(err.value)


@pytest.mark.parametrize("ok", [0, 2, np.int64(1), np.int32(2), np.uint8(0), np.array(1)])
def test_python_and_numpy_integers_accepted(env, ok):
    acts = good(env)
    acts["robot_0"] = ok
    env.step(acts)


def test_unknown_and_missing_agents(env):
    acts = good(env)
    acts["robot_9"] = 1
    with pytest.raises(ValueError, match=r"robot_9.*expected"):
        env.step(acts)
    acts = good(env)
    del acts["robot_2"]
    with pytest.raises(ValueError, match=r"missing.*robot_2"):
        env.step(acts)
    with pytest.raises(TypeError, match="dict"):
        env.step([1, 1, 1])
    with pytest.raises(ValueError, match="robot_7"):
        env.action_space("robot_7")
    with pytest.raises(ValueError, match="robot_7"):
        env.observation_space("robot_7")


def test_calls_out_of_order():
    e = gt_tracking_env.parallel_env(max_cycles=2)
    for call in (lambda: e.step({}), e.state, e.game_state, lambda: e.scenario):
        with pytest.raises(RuntimeError, match="before reset"):
            call()
    e.reset(seed=0)
    e.step(good(e))
    e.step(good(e))
    with pytest.raises(RuntimeError, match="episode ended"):
        e.step({a: 1 for a in e.possible_agents})


@pytest.mark.parametrize(
    "config,match",
    [
        ({"scenario": "maze"}, r"scenario.*'maze'"),
        ({"n_robots": 0}, r"n_robots.*0"),
        ({"n_robots": 65}, r"n_robots.*65"),
        ({"n_robots": "3"}, r"n_robots.*'3'"),
        ({"n_robots": 2.0}, r"n_robots.*2.0"),
        ({"max_cycles": 0}, r"max_cycles.*0"),
        ({"render_mode": "ansi"}, r"render_mode.*'ansi'"),
        ({"init_noise": -0.1}, r"init_noise.*-0.1"),
        ({"init_noise": float("nan")}, r"init_noise.*nan"),
        ({"params": {"vgg": 1}}, r"vgg"),
        ({"params": 3}, r"params.*3"),
        ({"formation": -1.0}, r"formation.*-1.0"),
        ({"formation": np.zeros((2, 2))}, r"formation.*\(3, 2\)"),
        ({"formation": "ring"}, r"formation.*'ring'"),
        ({"scenario": "paper", "n_obstacles": 3}, r"n_obstacles.*3"),
        ({"scenario": "random", "n_obstacles": -1}, r"n_obstacles.*-1"),
        ({"substeps": 1}, r"substeps.*1"),
        ({"obs_obstacles": -2}, r"obs_obstacles.*-2"),
        ({"params": Params(K1=(1.0, 2.0))}, r"K1.*2 per-robot values.*3"),
        ({"params": Params(Iref3=(0.0, 0.04))}, r"Iref3.*2 values.*3"),
    ],
)
def test_bad_config(config, match):
    with pytest.raises(ValueError, match=match):
        gt_tracking_env.parallel_env(**config)


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("vg", -0.01, r"vg.*> 0.*-0.01"),
        ("vmax", 0.0, r"vmax.*> 0"),
        ("Dr", float("inf"), r"Dr.*finite"),
        ("kf", float("nan"), r"kf.*finite"),
        ("km", 0, r"km.*> 0"),
        ("T0", 0.1, r"T0.*0 <= T0 < dt.*0.1"),
        ("T0", -0.01, r"T0.*>= 0"),
        ("dt", "0.1", r"dt.*real number.*'0.1'"),
        ("K2", -1.0, r"K2.*>= 0"),
        ("K3", [1.0, float("nan")], r"K3.*finite"),
        ("Ith", None, r"Ith.*None"),
        ("obstacle_radius", 0.0, r"obstacle_radius.*> 0"),
    ],
)
def test_bad_params(field, value, match):
    with pytest.raises(ValueError, match=match):
        Params(**{field: value})


def test_params_accept_per_robot_weights_and_are_frozen():
    p = Params(K1=[1.0, 2.0, 3.0])
    assert p.K1 == (1.0, 2.0, 3.0)
    assert p.weights(3)[:, 0].tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(AttributeError):
        p.vg = 1.0  # frozen
    assert hash(Params()) == hash(Params())


def test_unknown_reset_option_warns(env):
    with pytest.warns(UserWarning, match="colour"):
        env.reset(seed=0, options={"colour": 1})
    with pytest.raises(ValueError, match="init_noise"):
        env.reset(seed=0, options={"init_noise": -1})
    assert math.isfinite(env.state()[0])


def test_reset_takes_numpy_seeds_and_refuses_odd_options():
    a = gt_tracking_env.parallel_env(scenario="random")
    b = gt_tracking_env.parallel_env(scenario="random")
    np.testing.assert_array_equal(a.reset(seed=np.int64(3))[0]["robot_0"], b.reset(seed=3)[0]["robot_0"])
    for bad, match in (([("init_noise", 0.1)], r"options must be a dict.*init_noise"), ("x", "options must be a dict")):
        with pytest.raises(ValueError, match=match):
            a.reset(seed=0, options=bad)
    for bad in (-1, 1.5, "3", True):
        with pytest.raises(ValueError, match="seed must be"):
            a.reset(seed=bad)


@pytest.mark.parametrize("config, match", [
    ({"formation": 5.0}, r"formation reaches 5 m.*at most .*1.9 m"),
    ({"formation": np.array([[-3.0, 0.0], [0.0, 0.8], [0.0, -0.8]])}, r"formation reaches 3 m"),
    ({"params": {"vmax": 5.0}}, r"substeps=10 .*0.05 m in one substep.*substeps >= 112"),
    ({"params": {"dt": 5.0}}, r"dt=5.0 s.*substeps >= 27"),
    ({"params": {"vmax": 0.3}, "substeps": 2}, r"substeps=2 .*0.015 m in one substep.*use substeps >= 8"),
])
def test_configs_that_would_leave_the_arena_or_tunnel_are_refused(config, match):
    with pytest.raises(ValueError, match=match):
        gt_tracking_env.parallel_env(**config)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["paper", "random"])
def test_at_the_physics_limits_robots_stay_inside_and_observations_in_their_space(scenario):
    from gt_tracking_env.config import ARENA_MARGIN
    from gt_tracking_env.physics import MAX_SUBSTEP_TRAVEL

    dr = Params().Dr
    fastest = MAX_SUBSTEP_TRAVEL * dr / 0.01 * 0.999  # 10 substeps of 0.01 s
    env = gt_tracking_env.parallel_env(scenario=scenario, n_robots=8, formation=ARENA_MARGIN - dr - 0.01,
                                       params={"vmax": fastest, "kp": 50.0}, max_cycles=1500)
    space, rng = env.observation_space("robot_0"), np.random.default_rng(0)
    for seed in range(2):
        obs, _ = env.reset(seed=seed)
        x0, y0, x1, y1 = env.scenario.arena
        while env.agents:
            obs, *_ = env.step({a: int(rng.integers(3)) for a in env.agents})
            p = env.game_state().positions
            assert (p[:, 0] > x0).all() and (p[:, 0] < x1).all() and (p[:, 1] > y0).all() and (p[:, 1] < y1).all()
            assert all(space.contains(o) for o in obs.values())
            assert env.state_space.contains(env.state())


@pytest.mark.slow
@pytest.mark.parametrize("n_obstacles, seeds", [(14, 60), (20, 40), (32, 20)])
def test_every_accepted_obstacle_count_resets_at_every_seed(n_obstacles, seeds):
    env = gt_tracking_env.parallel_env(scenario="random", n_robots=16, n_obstacles=n_obstacles)
    for seed in range(seeds):
        env.reset(seed=seed)
        assert len(env.scenario.obstacles) == n_obstacles
