"""Pure-strategy equilibria of the robots' cost game (Eqs. 19-24), vectorised in numpy.

A game is a cost tensor `C` of shape (N, A, …, A) (A = 3 actions in the env, any A >= 1
works here): `C[i, d_1, …, d_N]` is robot i's cost for the joint action d. Lower is better.
Rules, including the resolved gaps (fallback, tie-breaks, strong Stackelberg), follow
SPEC.md, "Equilibria".
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

#: Largest team handled (3^10 = 59,049 joint actions).
MAX_PLAYERS = 10

Profile = tuple[int, ...]


def _check(costs: np.ndarray) -> np.ndarray:
    c = np.asarray(costs, dtype=float)
    if c.ndim < 2:
        raise ValueError(f"cost tensor must have shape (N, A, ..., A) with N >= 1, got shape {c.shape}")
    n = c.shape[0]
    if n > MAX_PLAYERS:
        raise ValueError(f"cost tensor has N={n} players; at most {MAX_PLAYERS} are supported")
    if c.ndim != n + 1:
        raise ValueError(
            f"cost tensor for N={n} players must have {n + 1} dimensions (N, A, ..., A), "
            f"got shape {c.shape}"
        )
    if any(a < 1 for a in c.shape[1:]):
        raise ValueError(f"cost tensor has an empty action axis: shape {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("cost tensor contains non-finite values (NaN or inf)")
    return c


def tolerance(costs: np.ndarray) -> float:
    """SPEC's tolerance for ties and zero regret: 1e-12 · max(1, max |C|)."""
    return 1e-12 * max(1.0, float(np.max(np.abs(costs))))


def regrets(costs: np.ndarray, players: list[int] | None = None) -> np.ndarray:
    """Regret ρ(d) = max_i [I_i(d) − min_b I_i(b, d_−i)] of every profile, shape (A, …, A).

    Args:
        costs: cost tensor (N, A, …, A).
        players: the players whose deviations count (default all); others are held fixed.
    """
    return _regrets(_check(costs), players)


def _regrets(c: np.ndarray, players: list[int] | None = None) -> np.ndarray:
    """`regrets` on an already validated tensor (the decision rules validate once)."""
    players = list(range(c.shape[0])) if players is None else players
    rho = np.zeros(c.shape[1:])
    for i in players:
        np.maximum(rho, c[i] - c[i].min(axis=i, keepdims=True), out=rho)
    return rho


def _unravel(flat: np.ndarray, shape: tuple[int, ...]) -> list[Profile]:
    if not shape:  # a game without players left (a lone Stackelberg leader)
        return [() for _ in flat]
    return [tuple(int(x) for x in p) for p in zip(*np.unravel_index(flat, shape))]


def pure_nash_equilibria(costs: np.ndarray) -> list[Profile]:
    """All pure Nash equilibria (Eq. 19): profiles with ρ(d) <= tol, sorted."""
    c = _check(costs)
    rho = _regrets(c)
    return _unravel(np.flatnonzero(rho <= tolerance(c)), rho.shape)


def _candidates(rho: np.ndarray, tol: float) -> tuple[np.ndarray, float]:
    """Pure equilibria, or the minimal-regret profiles when none exists ([resolved]).

    Returns a boolean mask of candidates and ε (0 when a pure equilibrium exists)."""
    best = float(rho.min())
    if best <= tol:
        return rho <= tol, 0.0
    return rho <= best + tol, best


def selection_scores(costs: np.ndarray, players: list[int] | None = None) -> np.ndarray:
    """Eqs. 23-24: Σ_i (I_i + |I_i − mean_j I_j|) over `players` for every profile, (A, …, A)."""
    c = np.asarray(costs, dtype=float)
    sub = c if players is None else c[players]
    mean = sub.mean(axis=0)
    return (sub + np.abs(sub - mean)).sum(axis=0)


def _select(scores: np.ndarray, mask: np.ndarray, tol: float) -> int:
    """Flat index of the selected profile: minimal score among `mask`; ties → smallest profile."""
    masked = np.where(mask, scores, np.inf)
    best = masked.min()
    return int(np.flatnonzero(masked <= best + tol)[0])


@dataclass(frozen=True)
class Decision:
    """A joint action and how it was reached.

    Attributes:
        profile: the joint action (d_1, …, d_N).
        mode: "nash", "stackelberg" or "team_optimum".
        leader: the Stackelberg leader, or None.
        equilibria: the candidate profiles the selection chose from (for Stackelberg: the
            followers' candidates under the chosen leader action, as full profiles).
        pure: whether those candidates are pure equilibria (False: minimal-regret fallback).
        epsilon: the fallback's regret ε (0 when pure).
        costs: each robot's cost I_i at the chosen profile, shape (N,).
        i_max: max_i I_i at the Nash decision (the switching rule's I_MAX), when computed.
    """

    profile: Profile
    mode: str
    leader: int | None
    equilibria: list[Profile]
    pure: bool
    epsilon: float
    costs: np.ndarray
    i_max: float | None = None
    regret: float = field(default=0.0)


def _costs_at(c: np.ndarray, profile: Profile) -> np.ndarray:
    return c[(slice(None),) + profile].copy()


def nash_details(costs: np.ndarray) -> Decision:
    """Nash decision with its details: selection (Eq. 23) over the pure equilibria, or over
    the minimal-regret profiles when none exists."""
    c = _check(costs)
    tol = tolerance(c)
    rho = _regrets(c)
    mask, eps = _candidates(rho, tol)
    flat = _select(selection_scores(c), mask, tol)
    profile = _unravel(np.array([flat]), rho.shape)[0]
    chosen = _costs_at(c, profile)
    return Decision(
        profile=profile, mode="nash", leader=None,
        equilibria=_unravel(np.flatnonzero(mask), rho.shape), pure=eps == 0.0, epsilon=eps,
        costs=chosen, i_max=float(chosen.max()), regret=float(rho[profile]),
    )


def nash_decision(costs: np.ndarray) -> Profile:
    """The Nash decision S_N (see `nash_details`)."""
    return nash_details(costs).profile


def stackelberg_details(costs: np.ndarray, leader: int) -> Decision:
    """Strong Stackelberg decision with `leader` L (Eqs. 21-22, [resolved] in SPEC).

    For each leader action d_L the followers' game (d_L fixed) gives its pure equilibria
    (minimal-regret fallback); among them those minimising I_L are kept and Eq. 23 over the
    followers selects one. The leader takes the d_L whose response gives the smallest I_L
    (ties → smallest d_L). Hence I_L(Stackelberg) <= I_L(Nash) whenever a pure Nash
    equilibrium exists (Eq. 22).
    """
    c = _check(costs)
    n = c.shape[0]
    if isinstance(leader, bool) or not isinstance(leader, (int, np.integer)) or not 0 <= leader < n:
        raise ValueError(f"leader must be an integer robot index in [0, {n - 1}], got {leader!r}")
    leader = int(leader)
    tol = tolerance(c)
    followers = [i for i in range(n) if i != leader]
    rho = _regrets(c, followers)  # the leader's own deviations do not count
    scores = selection_scores(c, followers) if followers else np.zeros(c.shape[1:])
    best: tuple[float, int, np.ndarray, float, int] | None = None
    for d_l in range(c.shape[1 + leader]):
        index = (slice(None),) * leader + (d_l,)
        rho_l = rho[index]
        mask, eps = _candidates(rho_l, tol)
        cost_l = c[leader][index]
        min_cost = np.where(mask, cost_l, np.inf).min()
        keep = mask & (cost_l <= min_cost + tol)
        flat = _select(scores[index], keep, tol)
        if best is None or min_cost < best[0] - tol:
            best = (float(min_cost), d_l, mask, eps, flat)
    assert best is not None
    _, d_l, mask, eps, flat = best
    sub_shape = c.shape[1:leader + 1] + c.shape[leader + 2:]

    def full(p: Profile) -> Profile:
        return p[:leader] + (d_l,) + p[leader:]

    profile = full(_unravel(np.array([flat]), sub_shape)[0])
    return Decision(
        profile=profile, mode="stackelberg", leader=leader,
        equilibria=[full(p) for p in _unravel(np.flatnonzero(mask), sub_shape)],
        pure=eps == 0.0, epsilon=eps, costs=_costs_at(c, profile), regret=float(rho[profile]),
    )


def stackelberg_decision(costs: np.ndarray, leader: int) -> Profile:
    """The strong Stackelberg decision with `leader` (see `stackelberg_details`)."""
    return stackelberg_details(costs, leader).profile


def leader_of(nash: Decision) -> int:
    """The paper's leader: the robot with the largest cost at the Nash decision (ties → lowest)."""
    return int(np.argmax(nash.costs))


def switching_details(costs: np.ndarray, threshold: float) -> Decision:
    """Sec. 3.3: the Nash decision S_N unless I_MAX = max_i I_i(S_N) >= `threshold`, in
    which case the Stackelberg decision with leader argmax_i I_i(S_N)."""
    nash = nash_details(costs)
    assert nash.i_max is not None
    if nash.i_max < threshold:
        return nash
    return replace(stackelberg_details(costs, leader_of(nash)), i_max=nash.i_max)


def always_stackelberg_details(costs: np.ndarray) -> Decision:
    """Stackelberg at every step, with the switching rule's leader (argmax_i I_i(S_N))."""
    return switching_details(costs, -np.inf)


def team_optimum_details(costs: np.ndarray) -> Decision:
    """The cooperative reference: the profile minimising Σ_i I_i (ties → smallest profile)."""
    c = _check(costs)
    tol = tolerance(c)
    total = c.sum(axis=0)
    flat = _select(total, np.ones(total.shape, dtype=bool), tol * c.shape[0])
    profile = _unravel(np.array([flat]), total.shape)[0]
    rho = _regrets(c)
    return Decision(
        profile=profile, mode="team_optimum", leader=None, equilibria=[profile], pure=True,
        epsilon=0.0, costs=_costs_at(c, profile), regret=float(rho[profile]),
    )
