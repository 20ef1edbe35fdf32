"""Baseline controllers: the paper's game-theoretic decisions and simple references, behind one
policy contract (`Policy`, checked by `policy_api_test`)."""

from .contract import INFO_KEYS, Policy, PolicyContractError, policy_api_test, policy_info
from .policies import make_policy, register_policy

__all__ = ["INFO_KEYS", "Policy", "PolicyContractError", "make_policy", "policy_api_test", "policy_info",
           "register_policy"]
