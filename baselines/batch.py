"""Controllers for every world of a batched env in one call.

    batch = gt_tracking_env.batched_env(n_worlds=64, scenario="random")
    controller = BatchPolicy("switching", batch.n_worlds)
    obs, _ = batch.reset(seed=0)
    controller.reset(seed=0)
    while True:
        obs, rewards, terminated, truncated, infos = batch.step(controller.act(obs, batch))

`BatchPolicy` holds one policy of `baselines.policies` per world (each keeps its own state:
counters, the previous decision a best-response search starts from) and asks each for its
world's joint action through `batch.world(k)` — the same decision rules on the same game
states, so the actions are exactly the per-world decisions (tested). The decisions are
computed world by world (from ~30 µs per world at N = 3); what the batch saves is the env's
side. A learned policy (`LearnedPolicy`) decides for all worlds in one forward pass (the
same actions as world by world in our tests; torch may round a row of a larger batch
differently, which could flip a near-tie).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from gt_tracking_env.validation import check_int

from .learned import LearnedPolicy, _learned_info
from .policies import Policy, make_policy


class BatchPolicy:
    """One policy per world, all worlds decided in one `act` call.

    Args:
        policy: a policy name for `make_policy` (e.g. "switching", "nash(method=best_response)",
            "ppo:models/ppo_n3.zip") or a constructor returning a fresh policy.
        n_worlds: the batch's B.

    Attributes:
        policies: the per-world policies; `infos` their `info` after the last `act`.
    """

    def __init__(self, policy: str | Callable[[], Policy], n_worlds: int) -> None:
        self.n_worlds = check_int("n_worlds", n_worlds, 1)
        make = (lambda: make_policy(policy)) if isinstance(policy, str) else policy
        first = make()
        # a learned policy is stateless between steps: one network serves every world at once
        self.shared = first if isinstance(first, LearnedPolicy) else None
        self.policies = [first] * self.n_worlds if self.shared else [first] + [make() for _ in range(self.n_worlds - 1)]
        self.name = first.name
        self.infos: list[dict[str, Any]] = [{} for _ in range(self.n_worlds)]

    def reset(self, seed: int | None = None, worlds: Any = None) -> None:
        """Reset the policies of `worlds` (default all); policy k gets seed + k."""
        for k in range(self.n_worlds) if worlds is None else worlds:
            self.policies[k].reset(seed=None if seed is None else seed + int(k))

    def act(self, observations: np.ndarray, batch: Any, worlds: Any = None) -> np.ndarray:
        """The joint actions (B, N) for `observations` (B, N, D) of `batch`; only `worlds` (default
        all) are decided, the others get action 1 (straight)."""
        if getattr(batch, "n_worlds", None) != self.n_worlds:
            raise ValueError(f"batch has {getattr(batch, 'n_worlds', None)} worlds; this BatchPolicy serves {self.n_worlds}")
        chosen = range(self.n_worlds) if worlds is None else [int(k) for k in worlds]
        actions = np.ones((self.n_worlds, batch.n_robots), dtype=np.int64)
        if self.shared is not None:
            return self._act_shared(observations, batch, list(chosen), actions)
        agents = batch.possible_agents
        for k in chosen:
            policy = self.policies[k]
            joint = policy.act(dict(zip(agents, observations[k])), batch.world(k))
            actions[k] = [joint[a] for a in agents]
            self.infos[k] = policy.info
        return actions

    def _act_shared(self, observations: np.ndarray, batch: Any, chosen: list[int], actions: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        if chosen:
            policy = self.shared
            assert policy is not None
            policy._check_spaces(batch.world(chosen[0]))
            flat = np.asarray(observations)[chosen].reshape(-1, observations.shape[-1])
            joint, _ = policy.model.predict(flat, deterministic=policy.deterministic)
            actions[chosen] = np.asarray(joint).reshape(len(chosen), -1)
        info = _learned_info(start)
        info["decision_time"] /= max(1, len(chosen))  # per world, as the per-world policies report it
        for k in chosen:
            self.infos[k] = dict(info)
        return actions
