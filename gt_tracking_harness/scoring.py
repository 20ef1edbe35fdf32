"""Score a policy of one's own against the baselines on the evaluation script's episodes.

`score_policy` runs a policy object, a class of one or a function `act(observations, env)` on
the same seeded episodes as the baselines (the canonical noise-free episode and one jittered
episode per seed) and returns the rows and the table the evaluation script writes, without
touching the registry of `baselines.policies`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from baselines.policies import as_policy
from gt_tracking_env import EnvConfig

from .episodes import episode_specs, run_episode, run_many
from .execution import Runner
from .summaries import summarise, summary_markdown


@dataclass(frozen=True)
class Scores:
    """What `score_policy` measured: `rows` (one per policy × episode, the columns of
    metrics.csv), `summary` (policy → metric → mean and std) and `table` (Markdown, as in
    summary.md)."""

    rows: list[dict[str, Any]]
    summary: dict[str, dict[str, dict[str, float]]]
    table: str


def score_policy(policy: Any, baselines: Sequence[str] = ("nash", "switching"),
                 env: EnvConfig | Mapping[str, Any] | None = None, seeds: Sequence[int] = tuple(range(10)),
                 init_noise: float = 0.05, canonical: bool = True, runner: Runner = Runner(),
                 name: str | None = None) -> Scores:
    """The policy's rows and summary beside the baselines', on the same episodes.

    Args:
        policy: a policy object (`act(observations, env)`, `reset(seed)`, optional `name` and
            `info`), a class of one (instantiated without arguments), a function
            `act(observations, env) -> {agent: action}`, or a policy name of
            `baselines.policies.make_policy` ("switching(threshold=8.4)", "actor:shipped-n3",
            "my_module:my_policy").
        baselines: policy names to run beside it on the same episodes.
        env: the env config of every episode (an `EnvConfig` or a dict of its keys); default
            the paper scenario at N = 3.
        seeds: one episode jittered by `init_noise` [m] per seed, as the evaluation script's.
        canonical: also run the noise-free canonical episode.
        runner: where the baselines' episodes run (and a named policy's): `Runner(workers=2)`
            for a local pool, `Runner(ray_address=...)` for a Ray cluster; an object or function
            runs in this process.
        name: the policy's name in the rows (default: its `name`, or the function's name).
    """
    if isinstance(env, Mapping):
        env = EnvConfig(**env)
    elif env is not None and not isinstance(env, EnvConfig):
        raise TypeError(f"env must be an EnvConfig, a dict of its keys or None, got {type(env).__name__}")
    env = env or EnvConfig()
    seeds = tuple(int(k) for k in seeds)
    if isinstance(policy, str):
        names = (policy, *[b for b in baselines if b != policy])
        rows = [r.metrics for r in run_many(episode_specs(names, seeds, init_noise, canonical, env), runner)]
    else:
        policy = as_policy(policy, name)
        if policy.name in baselines:
            raise ValueError(f"the policy's name {policy.name!r} is one of the baselines {list(baselines)}; pass name=")
        rows = [run_episode(spec, policy=policy).metrics
                for spec in episode_specs((policy.name,), seeds, init_noise, canonical, env)]
        rows += [r.metrics for r in run_many(episode_specs(tuple(baselines), seeds, init_noise, canonical, env),
                                             runner)]
    summary = summarise(rows)
    header = (f"# Scores: {env.scenario} scenario, N = {env.n_robots}\n\n"
              f"Mean ± std over {'the canonical episode and ' if canonical else ''}seeds {list(seeds)} "
              f"(init_noise = {init_noise} m).")
    return Scores(rows, summary, summary_markdown(summary, [], header))
