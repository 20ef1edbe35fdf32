"""PettingZoo's own conformance tests, on the paper scenario and random scenarios."""

import functools

import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    state_test,
)
from pettingzoo.utils import parallel_to_aec

import gt_tracking_env

CONFIGS = [
    {"scenario": "paper"},
    {"scenario": "paper", "init_noise": 0.05},
    {"scenario": "random", "n_robots": 1},
    {"scenario": "random", "n_robots": 2, "n_obstacles": 0},
    {"scenario": "random", "n_robots": 5, "n_obstacles": 6},
    {"scenario": "random", "n_robots": 8, "init_noise": 0.03},
    {"scenario": "random", "n_robots": 16, "n_obstacles": 3},
    # the observation options: what the controllers read, the k nearest robots
    {"scenario": "paper", "observation": "team"},
    {"scenario": "random", "n_robots": 5, "observe_robots": 3},
    {"scenario": "random", "n_robots": 2, "observe_robots": 4, "observation": "team"},
]
IDS = [",".join(f"{k}={v}" for k, v in c.items()) for c in CONFIGS]


@pytest.mark.parametrize("config", CONFIGS, ids=IDS)
def test_parallel_api(config):
    parallel_api_test(gt_tracking_env.parallel_env(max_cycles=300, **config), num_cycles=400)


@pytest.mark.parametrize("config", CONFIGS, ids=IDS)
def test_aec_api_from_parallel(config):
    env = parallel_to_aec(gt_tracking_env.parallel_env(max_cycles=200, **config))
    api_test(env, num_cycles=300)


@pytest.mark.parametrize("config", CONFIGS[:3], ids=IDS[:3])
def test_aec_api_env(config):
    api_test(gt_tracking_env.env(max_cycles=200, **config), num_cycles=300)


@pytest.mark.parametrize("config", CONFIGS, ids=IDS)
def test_parallel_seed(config):
    parallel_seed_test(functools.partial(gt_tracking_env.parallel_env, **config), num_cycles=100)


@pytest.mark.parametrize("config", [CONFIGS[0], CONFIGS[4]], ids=[IDS[0], IDS[4]])
def test_render(config):
    render_test(functools.partial(gt_tracking_env.env, **config))


def test_max_cycles():
    max_cycles_test(gt_tracking_env)


@pytest.mark.parametrize("config", CONFIGS, ids=IDS)
def test_state(config):
    state_test(
        gt_tracking_env.env(max_cycles=200, **config),
        gt_tracking_env.parallel_env(max_cycles=200, **config),
        num_cycles=50,
    )


def test_registered_with_pettingzoo():
    import pettingzoo

    if not hasattr(pettingzoo, "register"):
        pytest.skip(f"pettingzoo {pettingzoo.__version__} has no registry (1.27+)")
    par = pettingzoo.make("parallel", gt_tracking_env.ENV_ID, n_robots=4)
    assert isinstance(par, gt_tracking_env.TargetTrackingEnv) and par.possible_agents[-1] == "robot_3"
    aec = pettingzoo.make("aec", gt_tracking_env.ENV_ID)
    aec.reset(seed=1)
    assert aec.agent_selection == "robot_0"
