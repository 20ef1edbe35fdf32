"""Tianshou 2.1 recipe: independent DQN per robot on the AEC form of the env (hand-run; see
README, "Use with your library"). Tianshou's PettingZooEnv wraps AEC envs, so the env is
`gt_tracking_env.env(...)`, not `parallel_env`.

    pip install torch==2.13.0 && pip install tianshou==2.1.0 && pip install -e .
    python docs/recipes/tianshou_dqn.py
"""

import time

import numpy as np
import torch
from tianshou.algorithm import DQN, MultiAgentOffPolicyAlgorithm
from tianshou.algorithm.modelfree.dqn import DiscreteQLearningPolicy
from tianshou.algorithm.optim import AdamOptimizerFactory
from tianshou.data import Collector, CollectStats, VectorReplayBuffer
from tianshou.env import DummyVectorEnv
from tianshou.env.pettingzoo_env import PettingZooEnv
from tianshou.trainer import OffPolicyTrainerParams
from tianshou.utils.net.common import Net

import gt_tracking_env


def make_env() -> PettingZooEnv:
    return PettingZooEnv(gt_tracking_env.env(scenario="random", max_cycles=200))


def main() -> None:
    start = time.perf_counter()
    env = make_env()
    algorithms = []
    for _ in env.agents:
        net = Net(state_shape=env.observation_space.shape, action_shape=int(env.action_space.n), hidden_sizes=[64, 64])
        policy = DiscreteQLearningPolicy(model=net, action_space=env.action_space, eps_training=0.1, eps_inference=0.0)
        algorithms.append(DQN(policy=policy, optim=AdamOptimizerFactory(lr=1e-3), gamma=0.98,
                              n_step_return_horizon=1, target_update_freq=200))
    marl = MultiAgentOffPolicyAlgorithm(algorithms=algorithms, env=env)
    train_envs, test_envs = DummyVectorEnv([make_env] * 4), DummyVectorEnv([make_env] * 2)
    np.random.seed(0)
    torch.manual_seed(0)
    train_envs.seed(0)
    test_envs.seed(1)
    train = Collector[CollectStats](marl, train_envs, VectorReplayBuffer(20_000, len(train_envs)), exploration_noise=True)
    test = Collector[CollectStats](marl, test_envs, exploration_noise=True)
    train.reset()
    train.collect(n_step=400)
    result = marl.run_training(OffPolicyTrainerParams(
        training_collector=train, test_collector=test, max_epochs=2, epoch_num_steps=2000,
        collection_step_num_env_steps=40, test_step_num_episodes=2, batch_size=64,
        update_step_num_gradient_steps_per_sample=0.1, test_in_training=False, show_progress=False,
        multi_agent_return_reduction=lambda rews: rews.mean(axis=1),
    ))
    print(f"tianshou: {result.timing.total_time:.1f} s training, best test return {result.best_reward:.1f}, "
          f"{time.perf_counter() - start:.1f} s in all")


if __name__ == "__main__":
    main()
