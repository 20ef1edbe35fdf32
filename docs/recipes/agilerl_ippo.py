"""AgileRL 2.58 recipe: IPPO on the parallel env through AgileRL's vectorised PettingZoo env
and its own on-policy training loop, a population of one (hand-run; see README, "Use with your
library"). AgileRL 2.58 pins pettingzoo < 1.27, which our floor (1.24.3) allows; it also needs
`peft`, which it does not declare.

    pip install torch==2.13.0 && pip install "agilerl==2.58.*" peft && pip install -e .
    python docs/recipes/agilerl_ippo.py
"""

import time

from agilerl.algorithms import IPPO
from agilerl.training.train_multi_agent_on_policy import train_multi_agent_on_policy
from agilerl.vector.pz_async_vec_env import AsyncPettingZooVecEnv

import gt_tracking_env


def make_env():
    return gt_tracking_env.parallel_env(scenario="random", max_cycles=200)


def main() -> None:
    start = time.perf_counter()
    env = AsyncPettingZooVecEnv([make_env for _ in range(2)])
    env.reset(seed=0)
    agents = env.possible_agents
    agent = IPPO(
        observation_spaces=[env.single_observation_space(a) for a in agents],
        action_spaces=[env.single_action_space(a) for a in agents],
        agent_ids=agents, batch_size=256, learn_step=512, lr=3e-4, gamma=0.98, ent_coef=0.0,
        net_config={"encoder_config": {"hidden_size": [64, 64]}},
    )
    pop, fitnesses = train_multi_agent_on_policy(
        env, "gt_tracking", "IPPO", [agent], max_steps=4096, evo_steps=1024, eval_loop=1, verbose=False,
    )
    env.close()
    print(f"agilerl: {time.perf_counter() - start:.1f} s, fitness per evolution step {fitnesses}")


if __name__ == "__main__":
    main()
