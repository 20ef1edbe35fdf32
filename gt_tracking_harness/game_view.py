"""A game-theoretic view of any policy's play: at each step, how the joint action the policy
played stands in the paper's game at the state it was decided in.

- its **regret** ρ(d): the largest predicted cost (Eq. 14) a robot could save by changing
  only its own action (0 at a pure Nash equilibrium);
- whether it **equals the Nash decision** and **the switching decision** (the baselines'
  rules with their defaults, on the same state).

For a learned policy this says how far it plays from an equilibrium and from the
controllers' choices. The episode metrics `regret_mean`, `nash_agreement` and
`switching_agreement` are its means over the steps. Up to the exhaustive limit everything
comes from one compiled pass per step over the worlds (`baselines.batch.exhaustive_game_view`); above
it the references are the searching controllers (`BatchPolicy`, each world's search from its
own previous decision, as the policies do).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from baselines.batch import BatchPolicy, exhaustive_game_view, joint_action_regrets

#: The reference controllers a played joint action is compared with (`make_policy` names).
REFERENCES = ("nash", "switching")


class GameView:
    """The view for the worlds of one batched engine (a single env: its `engine`, B = 1)."""

    def __init__(self, n_worlds: int) -> None:
        self.references = {name: BatchPolicy(name, n_worlds) for name in REFERENCES}
        self.n_worlds = n_worlds

    def reset(self, seed: int | None = None) -> None:
        for policy in self.references.values():
            policy.reset(seed=seed)

    def observe(self, batch: Any, actions: np.ndarray, worlds: np.ndarray) -> dict[str, np.ndarray]:
        """For the joint actions (B, N) about to be played in `worlds` of `batch` (before the
        step): "regret" (B,) and "same_<reference>" (B,) bools; rows outside `worlds` unset."""
        if self.references["nash"].template.method_for(batch.n_robots) == "exhaustive":
            return exhaustive_game_view(batch, actions, worlds, self.references["switching"].compiled_rule(batch.params))
        out = {"regret": joint_action_regrets(batch, actions, worlds)}
        for name, policy in self.references.items():  # a compiled rule reads the engine, not observations
            out[f"same_{name}"] = (policy.act(None, batch, worlds=worlds) == actions).all(axis=1)
        return out
