"""The policy contract: every shipped policy passes `policy_api_test`, a policy written outside
the package passes it and registers by name, and each check fails for the bug it names."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pytest

from baselines import Policy, PolicyContractError, policy_api_test, register_policy
from baselines.batch import BatchPolicy
from baselines.policies import POLICIES, make_policy
from gt_tracking_env import EnvConfig

SHORT = EnvConfig(max_cycles=50)
HAS_TORCH = importlib.util.find_spec("torch") is not None


@pytest.mark.parametrize("name", ["nash", "stackelberg", "switching", "team_optimum", "random", "straight",
                                  "nash(method=best_response)", "rollout(horizon=2)"])
def test_every_shipped_controller_passes(name):
    passed = policy_api_test(name, SHORT, steps=8)
    assert "reproducible with the seed" in passed and "a copy acts alike" in passed


@pytest.mark.skipif(not HAS_TORCH, reason="needs torch (train extra)")
@pytest.mark.parametrize("name", ["ppo:shipped-n3", "actor:shipped-n3", "actor:shipped-rollout-n3"])
def test_the_shipped_learned_policies_pass(name):
    passed = policy_api_test(name, SHORT, steps=8)
    assert "act_worlds" in passed  # one call for every world of a batch
    batched = BatchPolicy(name, 3)
    assert batched.shared is not None  # the stateless hook is what BatchPolicy uses
    assert "one info per world" in policy_api_test(batched, SHORT, steps=4)


@pytest.mark.parametrize("name", ["switching", "random"])
def test_batch_policies_pass(name):
    passed = policy_api_test(BatchPolicy(name, 4), SHORT, steps=6)
    assert "one info per world" in passed


class TowardsSlot(Policy):
    """A user's policy written outside the package: turn towards the formation slot."""

    name = "towards_slot"

    def act(self, observations, env):
        where = env.unwrapped.observation_layout.slices["slot"]
        out = {}
        for agent, obs in observations.items():
            angle = float(np.arctan2(obs[where][1], obs[where][0]))
            out[agent] = 2 if angle > 0.1 else 0 if angle < -0.1 else 1
        return out


def test_a_users_policy_passes_and_registers_by_name():
    assert policy_api_test(TowardsSlot(), SHORT, steps=10)[0] == "name"
    register_policy("towards_slot_test", TowardsSlot)
    try:
        assert isinstance(make_policy("towards_slot_test"), TowardsSlot)
        with pytest.raises(ValueError, match="already registered"):
            register_policy("towards_slot_test", TowardsSlot)
        with pytest.raises(ValueError, match="is a shipped policy"):
            register_policy("nash", TowardsSlot)
        with pytest.raises(ValueError, match="a policy name must be"):
            register_policy("bad name(", TowardsSlot)
        with pytest.raises(TypeError, match="callable"):
            register_policy("not_callable", 3)
    finally:
        POLICIES.pop("towards_slot_test", None)


class Broken(TowardsSlot):
    """One bug per subclass: each must fail the check it names."""

    bug = ""

    def act(self, observations, env):
        actions = super().act(observations, env)
        if self.bug == "missing agent":
            actions.pop(next(iter(actions)))
        elif self.bug == "float action":
            actions = {a: 1.0 for a in actions}
        elif self.bug == "out of range":
            actions = {a: 3 for a in actions}
        elif self.bug == "mutates":
            next(iter(observations.values()))[0] += 1.0
        elif self.bug == "steps":
            env.step(actions)
        elif self.bug == "unseeded":
            rng = np.random.default_rng()
            actions = {a: int(rng.integers(0, 3)) for a in actions}
        elif self.bug == "bad info":
            self.info = {"messages": -1}
        elif self.bug == "odd key":
            self.info = {"thoughts": "none"}
        return actions


@pytest.mark.parametrize("bug,check", [
    ("missing agent", "one action per agent"),
    ("float action", "actions in {0, 1, 2}"),
    ("out of range", "actions in {0, 1, 2}"),
    ("mutates", "observations untouched"),
    ("steps", "env not stepped"),
    ("unseeded", "reproducible with the seed"),
    ("bad info", "info keys"),
    ("odd key", "info keys"),
])
def test_each_check_fails_for_its_bug(bug, check):
    policy = Broken()
    policy.bug = bug
    with pytest.raises(PolicyContractError, match=f"check '{check}'"):
        policy_api_test(policy, SHORT, steps=10)


def test_a_policy_that_refuses_the_env_is_named():
    class OnlyFour(TowardsSlot):
        def check_env(self, env):
            if len(env.possible_agents) != 4:
                raise ValueError(f"needs N = 4, got N = {len(env.possible_agents)}")

    with pytest.raises(PolicyContractError, match="check 'check_env'.*needs N = 4, got N = 3"):
        policy_api_test(OnlyFour(), SHORT)
    assert policy_api_test(OnlyFour(), SHORT.replace(n_robots=4), steps=3)


def test_a_stateless_policy_whose_batch_path_disagrees_fails():
    class Lying(TowardsSlot):
        stateless = True

        def act_worlds(self, observations):
            return np.zeros(len(observations), dtype=np.int64)

    with pytest.raises(PolicyContractError, match="check 'act_worlds'"):
        policy_api_test(Lying(), SHORT, steps=3)


def test_an_installed_packages_entry_point_is_a_policy_name(tmp_path, monkeypatch):
    """A distribution on the path that declares [gt_tracking_env.policies] gives a name
    make_policy takes (with settings), no registration call needed."""
    import baselines.policies as policies

    (tmp_path / "ep_policies_test.py").write_text(
        "class Turning:\n"
        "    def __init__(self, side=2):\n        self.side, self.info, self.name = side, {}, 'turning'\n"
        "    def reset(self, seed=None):\n        pass\n"
        "    def act(self, observations, env):\n        return {a: self.side for a in observations}\n")
    meta = tmp_path / "ep_policies_test-0.1.dist-info"
    meta.mkdir()
    (meta / "METADATA").write_text("Metadata-Version: 2.1\nName: ep-policies-test\nVersion: 0.1\n")
    (meta / "entry_points.txt").write_text("[gt_tracking_env.policies]\nturning_test = ep_policies_test:Turning\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(policies, "_ENTRY_POINTS_LOADED", False)
    try:
        policy = make_policy("turning_test(side=0)")
        assert policy.side == 0 and policy.name == "turning_test(side=0)"
        assert policy_api_test("turning_test", SHORT, steps=3)
    finally:
        POLICIES.pop("turning_test", None)
        sys.modules.pop("ep_policies_test", None)
