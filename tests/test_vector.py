"""The SB3 VecEnv adapter (skipped without the train extra)."""

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import gt_tracking_env  # noqa: E402
from gt_tracking_harness.vector import ParallelEnvVec, SubprocParallelEnvVec  # noqa: E402


def make(max_cycles=5):
    return lambda: gt_tracking_env.parallel_env(max_cycles=max_cycles, init_noise=0.02)


def test_slots_and_truncation_passed_as_truncation():
    venv = ParallelEnvVec([make(), make()])
    assert venv.num_envs == 6
    venv.seed(3)
    obs = venv.reset()
    assert obs.shape == (6, 29) and obs.dtype == np.float32
    for k in range(5):
        obs, rew, done, infos = venv.step(np.ones(6, dtype=int))
    assert done.all() and rew.shape == (6,)
    assert all(i["TimeLimit.truncated"] is True for i in infos)
    assert all(i["terminal_observation"].shape == (29,) for i in infos)
    assert not np.array_equal(obs, np.stack([i["terminal_observation"] for i in infos]))  # reset happened


def test_seeding_reproducible_and_copies_differ():
    a = ParallelEnvVec([make(), make()])
    b = ParallelEnvVec([make(), make()])
    a.seed(7)
    b.seed(7)
    oa, ob = a.reset(), b.reset()
    np.testing.assert_array_equal(oa, ob)
    assert not np.array_equal(oa[:3], oa[3:])  # copy 1 seeded 7, copy 2 seeded 10


@pytest.mark.slow
def test_subprocess_vec_env_matches_in_process():
    fns = [lambda: gt_tracking_env.parallel_env(scenario="random", max_cycles=7, init_noise=0.05) for _ in range(3)]
    a, b = ParallelEnvVec(fns, reward_scale=0.1), SubprocParallelEnvVec(fns, n_workers=2, reward_scale=0.1)
    a.seed(5)
    b.seed(5)
    np.testing.assert_array_equal(a.reset(), b.reset())
    rng = np.random.default_rng(0)
    for _ in range(10):
        act = rng.integers(0, 3, size=9)
        ra, rb = a.step(act), b.step(act)
        for x, y in zip(ra[:3], rb[:3]):
            np.testing.assert_array_equal(x, y)
        assert [i.get("TimeLimit.truncated") for i in ra[3]] == [i.get("TimeLimit.truncated") for i in rb[3]]
    assert b.get_attr("n_robots") == [3] * 9 and b.get_attr("max_cycles", [4]) == [7]
    b.set_attr("init_noise", 0.0, [8])
    assert b.get_attr("init_noise", [0, 8]) == [0.05, 0.0]
    assert b.env_method("game_state", indices=[3])[0].positions.shape == (3, 2)
    b.close()
    a.close()
    with pytest.raises(ValueError, match="n_workers"):
        SubprocParallelEnvVec(fns, n_workers=4)
    with pytest.raises(ValueError, match="reward_scale"):
        ParallelEnvVec(fns, reward_scale=float("nan"))


def _sub(n_workers=2, **kw):
    fns = [lambda: gt_tracking_env.parallel_env(max_cycles=50) for _ in range(2)]
    return SubprocParallelEnvVec(fns, n_workers=n_workers, **kw)


@pytest.mark.slow
def test_stopped_killed_and_failing_workers_are_named_and_close_ends_all():
    import os
    import signal

    from gt_tracking_harness.vector import WorkerError

    venv = _sub()
    venv.seed(0)
    venv.reset()
    venv.step(np.ones(6, dtype=int))  # workers warm (a cold start compiles the kernels)
    venv.timeout = 2.0
    pids = [p.pid for p in venv.processes]
    os.kill(pids[1], signal.SIGSTOP)
    try:
        with pytest.raises(WorkerError, match=rf"worker 1 \(pid {pids[1]}\) gave no answer within 2 s"):
            venv.step(np.ones(6, dtype=int))
    finally:
        os.kill(pids[1], signal.SIGCONT)
    venv.close()
    venv.close()  # idempotent
    assert not any(p.is_alive() for p in venv.processes)

    venv = _sub()
    venv.seed(0)
    venv.reset()
    os.kill(venv.processes[0].pid, signal.SIGKILL)
    with pytest.raises(WorkerError, match="worker 0 .* died"):
        venv.step(np.ones(6, dtype=int))
    venv.close()
    venv.close()
    assert not any(p.is_alive() for p in venv.processes)  # the survivor ended too

    venv = _sub()
    venv.seed(0)
    venv.reset()
    with pytest.raises(WorkerError, match=r"worker 0 .* failed:(.|\n)*action for 'robot_0' must be in \{0, 1, 2\}"):
        venv.step(np.full(6, 7))
    with pytest.raises(WorkerError, match="no attribute 'colour'"):
        venv.get_attr("colour")
    venv.close()


def test_fractional_actions_are_refused():
    venv = ParallelEnvVec([make(), make()])
    venv.seed(0)
    venv.reset()
    with pytest.raises(ValueError, match=r"whole numbers, got \[1.7\]"):
        venv.step(np.array([1.0, 1.7, 1.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        venv.step(np.ones(5, dtype=int))
    venv.step(np.ones(6))  # whole floats are fine


# --- the batched engine behind SB3 ---------------------------------------------------------


def test_batched_vec_env_slots_seeds_and_truncation():
    from gt_tracking_harness.vector import BatchedVecEnv

    venv = BatchedVecEnv(gt_tracking_env.batched_env(3, scenario="random", max_cycles=4, init_noise=0.02))
    assert venv.num_envs == 9
    venv.seed(11)
    obs = venv.reset()
    assert obs.shape == (9, 29) and obs.dtype == np.float32
    single = gt_tracking_env.parallel_env(scenario="random", max_cycles=4, init_noise=0.02)
    first, _ = single.reset(seed=12)  # world 1 is seeded 11 + 1; its robots are slots 3, 4, 5
    np.testing.assert_array_equal(obs[3:6], np.stack([first[a] for a in single.possible_agents]))
    actions = np.tile([0, 1, 2], 3)
    for step in range(4):
        obs, rew, done, infos = venv.step(actions)
        o, r, *_ = single.step(dict(zip(single.possible_agents, [0, 1, 2])))
    assert done.all() and rew.dtype == np.float32
    assert all(i["TimeLimit.truncated"] is True for i in infos)
    np.testing.assert_array_equal(np.stack([i["terminal_observation"] for i in infos[3:6]]),
                                  np.stack([o[a] for a in single.possible_agents]))
    np.testing.assert_allclose(rew[3:6], [r[a] for a in single.possible_agents], rtol=1e-6)
    with pytest.raises(ValueError, match=r"shape \(9,\)"):
        venv.step(np.ones(8, dtype=int))
    with pytest.raises(ValueError, match="whole numbers"):
        venv.step(np.full(9, 0.5))


@pytest.mark.slow
def test_ppo_trains_on_the_batched_vec_env_reproducibly():
    import torch
    from stable_baselines3 import PPO
    from gt_tracking_harness.training import without_log_folder

    from gt_tracking_harness.training import make_vec_env
    from gt_tracking_env import EnvConfig

    torch.set_num_threads(1)
    params = []
    for _ in range(2):
        venv = make_vec_env(EnvConfig(scenario="random", max_cycles=50), 4, batched=True)
        model = without_log_folder(PPO("MlpPolicy", venv, n_steps=32, batch_size=96, n_epochs=1, seed=3, verbose=0))
        model.learn(2 * 4 * 3 * 32)
        params.append(torch.cat([p.detach().ravel() for p in model.policy.parameters()]))
    assert torch.equal(params[0], params[1])
    with pytest.raises(ValueError, match="n_workers must be 0"):
        make_vec_env(EnvConfig(), 4, n_workers=2, batched=True)
