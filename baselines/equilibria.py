"""Pure-strategy equilibria of the robots' cost game (Eqs. 19-24): the rules, then their fast forms.

A game is a cost tensor `C` of shape (N, A, …, A) (A = 3 actions in the env, any A >= 1
works here): `C[i, d_1, …, d_N]` is robot i's cost for the joint action d. Lower is better.
Rules, including the resolved gaps (fallback, tie-breaks, strong Stackelberg), follow
SPEC.md, "Equilibria".

The first part states each rule by brute force over the profiles (`regret_reference`,
`nash_reference`, `stackelberg_reference`, ...): the definitions to read. The second part is
what the policies call — `pure_nash_equilibria`, `nash_details`, `stackelberg_details`,
`switching_details`, `team_optimum_details` — with the loops over all profiles compiled in
`baselines._kernels`; the tests check every fast rule against its definition.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np

from gt_tracking_env.model import MAX_TENSOR_ROBOTS
from gt_tracking_env.validation import is_integer, is_real

from . import _kernels

#: Largest team handled: the cost tensor's limit (3^10 = 59,049 joint actions).
MAX_PLAYERS = MAX_TENSOR_ROBOTS

Profile = tuple[int, ...]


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


# --- The rules, by definition (brute force; for reading and for the tests) -----------------


def tolerance(costs: np.ndarray) -> float:
    """SPEC's tolerance for ties and zero regret: 1e-12 · max(1, max |C|)."""
    return _tolerance(float(np.max(np.abs(costs))))


def _tolerance(largest_magnitude: float) -> float:
    return 1e-12 * max(1.0, largest_magnitude)


def all_profiles(costs: np.ndarray) -> list[Profile]:
    """Every joint action of the game, in lexicographic (C) order."""
    return list(itertools.product(*[range(a) for a in np.shape(costs)[1:]]))


def regret_reference(costs: np.ndarray, profile: Profile, players: list[int] | None = None) -> float:
    """Eqs. 19-20: ρ(d) = max_i [I_i(d) − min_b I_i(b, d_−i)] over `players` (default all).

    A profile is a pure Nash equilibrium when ρ(d) <= tol."""
    c = np.asarray(costs, dtype=float)
    d = tuple(profile)
    worst = 0.0
    for i in range(c.shape[0]) if players is None else players:
        best = min(c[(i,) + d[:i] + (b,) + d[i + 1:]] for b in range(c.shape[1 + i]))
        worst = max(worst, c[(i,) + d] - best)
    return worst


def selection_score_reference(costs: np.ndarray, profile: Profile, players: list[int] | None = None) -> float:
    """Eqs. 23-24: Σ_i (I_i(d) + |I_i(d) − mean_j I_j(d)|) over `players` (default all)."""
    c = np.asarray(costs, dtype=float)
    values = [c[(i,) + tuple(profile)] for i in (range(c.shape[0]) if players is None else players)]
    mean = sum(values) / len(values)
    return sum(x + abs(x - mean) for x in values)


def select_reference(costs: np.ndarray, candidates: list[Profile], players: list[int] | None = None) -> Profile:
    """Eq. 23's choice among `candidates`: the smallest score; ties within tol → the
    lexicographically smallest profile. With no players to score, the smallest candidate."""
    if players is not None and not players:
        return min(candidates)
    scores = {d: selection_score_reference(costs, d, players) for d in candidates}
    best = min(scores.values())
    return min(d for d in candidates if scores[d] <= best + tolerance(costs))


def nash_reference(costs: np.ndarray) -> tuple[list[Profile], Profile]:
    """The pure Nash equilibria (sorted) and the Nash decision: Eq. 23 over the equilibria, or
    over the minimal-regret profiles (ρ <= min ρ + tol) when none exists ([resolved])."""
    tol = tolerance(costs)
    rho = {d: regret_reference(costs, d) for d in all_profiles(costs)}
    pure = [d for d in rho if rho[d] <= tol]
    fallback = [d for d in rho if rho[d] <= min(rho.values()) + tol]
    return pure, select_reference(costs, pure or fallback)


def stackelberg_reference(costs: np.ndarray, leader: int, ties: str = "leader") -> Profile:
    """The strong Stackelberg decision with `leader` L (Eqs. 21-22, [resolved]).

    For each leader action d_L, the followers' game (d_L fixed) gives its pure equilibria
    (minimal-regret fallback); of those, the ones minimising I_L are kept and Eq. 23 over the
    followers picks one. The leader takes the d_L whose response gives the smallest I_L
    (ties → smallest d_L). `ties="eq23"`: Eq. 23 over all the followers' equilibria instead."""
    c = np.asarray(costs, dtype=float)
    tol = tolerance(c)
    followers = [i for i in range(c.shape[0]) if i != leader]
    best: tuple[float, Profile] | None = None
    for d_l in range(c.shape[1 + leader]):
        rho = {d: regret_reference(c, d, followers) for d in all_profiles(c) if d[leader] == d_l}
        floor = min(rho.values())
        responses = [d for d in rho if rho[d] <= (0.0 if floor <= tol else floor) + tol]
        if ties == "leader":
            leader_cost = min(c[(leader,) + d] for d in responses)
            kept = [d for d in responses if c[(leader,) + d] <= leader_cost + tol]
            choice = select_reference(c, kept, followers)
        else:
            choice = select_reference(c, responses, followers)
            leader_cost = c[(leader,) + choice]
        if best is None or leader_cost < best[0] - tol:
            best = (leader_cost, choice)
    assert best is not None
    return best[1]


def switching_reference(costs: np.ndarray, threshold: float) -> tuple[str, Profile]:
    """Sec. 3.3: the Nash decision S_N unless I_MAX = max_i I_i(S_N) >= threshold; then the
    Stackelberg decision with leader argmax_i I_i(S_N) (ties → lowest index)."""
    c = np.asarray(costs, dtype=float)
    _, nash = nash_reference(c)
    at_nash = c[(slice(None),) + nash]
    if at_nash.max() < threshold:
        return "nash", nash
    return "stackelberg", stackelberg_reference(c, int(np.argmax(at_nash)))


def team_optimum_reference(costs: np.ndarray) -> Profile:
    """The cooperative reference: the profile minimising Σ_i I_i (ties within N·tol → the
    lexicographically smallest)."""
    c = np.asarray(costs, dtype=float)
    totals = {d: float(c[(slice(None),) + d].sum()) for d in all_profiles(c)}
    best = min(totals.values())
    return min(d for d in totals if totals[d] <= best + tolerance(c) * c.shape[0])


# --- Checks ------------------------------------------------------------------------------


def _check(costs: np.ndarray) -> np.ndarray:
    c = np.asarray(costs, dtype=float)
    _check_shape(c)
    if not np.all(np.isfinite(c)):
        raise ValueError("cost tensor contains non-finite values (NaN or inf)")
    return c


def _check_shape(c: np.ndarray) -> None:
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
    if min(c.shape[1:]) < 1:
        raise ValueError(f"cost tensor has an empty action axis: shape {c.shape}")


def _checked(costs: np.ndarray) -> tuple[np.ndarray, float]:
    """`_check` and the tolerance from one pass for the extremes (NaN and ±inf show in them)."""
    c = np.asarray(costs, dtype=float)
    if c.ndim >= 2 and c.size:
        hi, lo = float(c.max()), float(c.min())
        if math.isfinite(hi) and math.isfinite(lo):
            _check_shape(c)
            return c, _tolerance(max(hi, -lo))
    return _check(c), 0.0  # raises with the precise message


def _check_players(players: object, n: int) -> tuple[int, ...]:
    """Player indices: integers in [0, n − 1] (checked before they reach compiled code)."""
    if isinstance(players, (str, bytes)) or not hasattr(players, "__iter__"):
        raise ValueError(f"players must be a sequence of robot indices in [0, {n - 1}], got {players!r}")
    out = tuple(players)
    bad = [p for p in out if not is_integer(p) or not 0 <= p < n]
    if bad:
        raise ValueError(f"players must be robot indices (integers in [0, {n - 1}]), got {bad!r} in {players!r}")
    return tuple(int(p) for p in out)


# --- The rules, fast (what the policies call) -----------------------------------------------


def regrets(costs: np.ndarray, players: list[int] | None = None) -> np.ndarray:
    """`regret_reference` of every profile at once, shape (A, …, A).

    Args:
        costs: cost tensor (N, A, …, A).
        players: the players whose deviations count (default all); others are held fixed.
    """
    c = _check(costs)
    return _regrets(c, None if players is None else _check_players(players, c.shape[0]))


def _regrets(c: np.ndarray, players: tuple[int, ...] | list[int] | None = None) -> np.ndarray:
    """`regrets` on an already validated tensor and players (the decision rules validate once)."""
    n = c.shape[0]
    shape = c.shape[1:]
    chosen = _int_array(tuple(range(n)) if players is None else tuple(players))
    return _kernels.regrets(np.ascontiguousarray(c).reshape(n, -1), _int_array(shape), chosen).reshape(shape)


@lru_cache(maxsize=256)
def _int_array(values: tuple[int, ...]) -> np.ndarray:
    out = np.array(values, dtype=np.int64)
    out.flags.writeable = False
    return out


def _unravel(flat: np.ndarray, shape: tuple[int, ...]) -> list[Profile]:
    if not shape:  # a game without players left (a lone Stackelberg leader)
        return [() for _ in flat]
    if math.prod(shape) <= 3**MAX_PLAYERS:
        table = _profiles(tuple(shape))
        return [table[i] for i in np.asarray(flat).tolist()]
    return [tuple(int(x) for x in p) for p in zip(*np.unravel_index(flat, shape))]


@lru_cache(maxsize=16)
def _profiles(shape: tuple[int, ...]) -> list[Profile]:
    """Every profile of a game in C (flat index) order, so that unravelling is a lookup."""
    return list(itertools.product(*map(range, shape)))


def pure_nash_equilibria(costs: np.ndarray) -> list[Profile]:
    """All pure Nash equilibria (Eq. 19): profiles with ρ(d) <= tol, sorted."""
    c, tol = _checked(costs)
    rho = _regrets(c)
    return _unravel(np.flatnonzero(rho <= tol), rho.shape)


def _select_among(c: np.ndarray, flat: np.ndarray, tol: float, players: list[int] | None = None) -> int:
    """`_select` with the Eq. 23 scores computed only for the candidates: `flat` holds their
    flat indices (ascending) into the profiles of the cost tensor c (N, ...)."""
    if len(flat) == 1 or (players is not None and not players):
        return int(flat[0])  # a single candidate, or nobody to score: the smallest candidate
    rows = c.reshape(c.shape[0], -1) if players is None else c.reshape(c.shape[0], -1)[players]
    return int(flat[_kernels.best_scored(np.ascontiguousarray(rows[:, flat]), tol)])  # C: one specialisation


def _select(scores: np.ndarray, mask: np.ndarray, tol: float) -> int:
    """Flat index of the selected profile: minimal score among `mask`; ties → smallest profile."""
    masked = np.where(mask, scores, np.inf)
    best = masked.min()
    return int(np.flatnonzero(masked <= best + tol)[0])


def _costs_at(c: np.ndarray, profile: Profile) -> np.ndarray:
    return c[(slice(None),) + profile].copy()


def nash_details(costs: np.ndarray) -> Decision:
    """Nash decision with its details: selection (Eq. 23) over the pure equilibria, or over
    the minimal-regret profiles when none exists."""
    c, tol = _checked(costs)
    shape = c.shape[1:]
    flat_costs = np.ascontiguousarray(c).reshape(c.shape[0], -1)
    flat, eps, candidates, rho = _kernels.nash(flat_costs, _int_array(shape), tol)
    chosen = flat_costs[:, flat].copy()
    return Decision(
        profile=_unravel([flat], shape)[0], mode="nash", leader=None,
        equilibria=_unravel(candidates, shape), pure=eps == 0.0, epsilon=float(eps),
        costs=chosen, i_max=float(chosen.max()), regret=float(rho[flat]),
    )


def nash_decision(costs: np.ndarray) -> Profile:
    """The Nash decision S_N (see `nash_details`)."""
    return nash_details(costs).profile


#: How the followers choose among their equilibria for a leader action ([resolved] in SPEC:
#: "leader", the strong Stackelberg reading; "eq23", the other reading of the paper).
FOLLOWER_TIES = ("leader", "eq23")


def stackelberg_details(costs: np.ndarray, leader: int, ties: str = "leader") -> Decision:
    """Strong Stackelberg decision with `leader` L (Eqs. 21-22, [resolved] in SPEC).

    For each leader action d_L the followers' game (d_L fixed) gives its pure equilibria
    (minimal-regret fallback); among them those minimising I_L are kept and Eq. 23 over the
    followers selects one. The leader takes the d_L whose response gives the smallest I_L
    (ties → smallest d_L). Hence I_L(Stackelberg) <= I_L(Nash) whenever a pure Nash
    equilibrium exists (Eq. 22).

    `ties="eq23"` is the other reading: the followers select among all their equilibria by
    Eq. 23 alone, whatever it costs the leader, who then picks the d_L whose response gives
    the smallest I_L (Eq. 22 may then fail).
    """
    if ties not in FOLLOWER_TIES:
        raise ValueError(f"ties must be one of {list(FOLLOWER_TIES)}, got {ties!r}")
    c, tol = _checked(costs)
    n = c.shape[0]
    if isinstance(leader, bool) or not isinstance(leader, (int, np.integer)) or not 0 <= leader < n:
        raise ValueError(f"leader must be an integer robot index in [0, {n - 1}], got {leader!r}")
    leader = int(leader)
    followers = [i for i in range(n) if i != leader]
    rho = _regrets(c, followers)  # the leader's own deviations do not count
    best: tuple[float, int, np.ndarray, float, int] | None = None
    for d_l in range(c.shape[1 + leader]):
        index = (slice(None),) * leader + (d_l,)
        # flat (1-D, C order) whatever N: the kernel is compiled once, not once per rank
        rho_l = np.ascontiguousarray(rho[index]).reshape(-1)
        mask, eps = _kernels.candidates(rho_l, tol)
        cost_l = np.ascontiguousarray(c[leader][index]).reshape(-1)
        if ties == "leader":
            min_cost = np.where(mask, cost_l, np.inf).min()
            keep = mask & (cost_l <= min_cost + tol)
            flat = _select_among(c[(slice(None),) + index], np.flatnonzero(keep), tol, followers)
        else:
            flat = _select_among(c[(slice(None),) + index], np.flatnonzero(mask), tol, followers)
            min_cost = cost_l[flat]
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


def stackelberg_decision(costs: np.ndarray, leader: int, ties: str = "leader") -> Profile:
    """The strong Stackelberg decision with `leader` (see `stackelberg_details`)."""
    return stackelberg_details(costs, leader, ties).profile


def leader_of(nash: Decision) -> int:
    """The paper's leader: the robot with the largest cost at the Nash decision (ties → lowest)."""
    return int(np.argmax(nash.costs))


def switching_details(costs: np.ndarray, threshold: float, leader: int | None = None,
                      ties: str = "leader") -> Decision:
    """Sec. 3.3: the Nash decision S_N unless I_MAX = max_i I_i(S_N) >= `threshold`, in
    which case the Stackelberg decision with leader argmax_i I_i(S_N) — or `leader`, when the
    caller picks it by another reading (e.g. the robot with the largest realised cost)."""
    if not is_real(threshold) or math.isnan(threshold):
        raise ValueError(f"threshold must be a real number (±inf allowed), got {threshold!r}")
    nash = nash_details(costs)
    assert nash.i_max is not None
    if nash.i_max < threshold:
        return nash
    chosen = leader_of(nash) if leader is None else leader
    return replace(stackelberg_details(costs, chosen, ties), i_max=nash.i_max)


def always_stackelberg_details(costs: np.ndarray, leader: int | None = None, ties: str = "leader") -> Decision:
    """Stackelberg at every step, with the switching rule's leader (argmax_i I_i(S_N))."""
    return switching_details(costs, -np.inf, leader, ties)


def team_optimum_details(costs: np.ndarray) -> Decision:
    """The cooperative reference: the profile minimising Σ_i I_i (ties → smallest profile)."""
    c, tol = _checked(costs)
    total = c.sum(axis=0)
    flat = _select(total, np.ones(total.shape, dtype=bool), tol * c.shape[0])
    profile = _unravel(np.array([flat]), total.shape)[0]
    rho = _regrets(c)
    return Decision(
        profile=profile, mode="team_optimum", leader=None, equilibria=[profile], pure=True,
        epsilon=0.0, costs=_costs_at(c, profile), regret=float(rho[profile]),
    )
