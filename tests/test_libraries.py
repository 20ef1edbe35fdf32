"""The env through other RL libraries' own PettingZoo integrations (each skipped when the
library is not installed; `make test` installs TorchRL, CI runs RLlib in its own venv)."""

import numpy as np
import pytest

import gt_tracking_env


def test_torchrl_wrapper_checker_and_rollout_carry_the_infos():
    pytest.importorskip("torchrl")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(gt_tracking_env.parallel_env(info_format="flat", max_cycles=60),
                            return_state=True, categorical_actions=True, seed=0)
    check_env_specs(env)
    td = env.rollout(150, break_when_any_done=False)  # two auto-resets
    robots = td["next", "robot"]
    info = robots["info"]
    assert set(info.keys()) == {"cost", "I1", "I2", "I3", "I4", "collisions_robot", "collisions_target",
                                "collisions_obstacle", "collisions_wall", "distance_to_target", "TimeLimit.truncated"}
    np.testing.assert_allclose(info["cost"].numpy(), -robots["reward"].squeeze(-1).numpy(), rtol=1e-6)
    assert info["cost"].shape == (150, 3) and bool(td["next", "truncated"].any())
    assert (info["distance_to_target"] > 0).all() and td["next", "state"].shape == (150, 28)
