"""Pure-strategy equilibria of the robots' cost game (Eqs. 19-24): the rules, then their fast forms.

A game is a cost tensor `C` of shape (N, A, …, A) (A = 3 actions in the env, any A >= 1
works here): `C[i, d_1, …, d_N]` is robot i's cost for the joint action d. Lower is better.
Rules, including the resolved gaps (fallback, tie-breaks, strong Stackelberg), follow
docs/model.md, "Equilibria".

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

from gt_tracking_env.model import MAX_TENSOR_ROBOTS, GameState, PredictedGame, check_profile, predicted_game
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
        regret: ρ of the chosen profile over the deciding players (for Stackelberg: the followers).
        method: "exhaustive" (every profile of the cost tensor) or "best_response" (the search
            of `nash_search_details` and its kin; see "Large teams" below).
        sweeps: best-response sweeps used in all (0 for the exhaustive rule).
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
    method: str = "exhaustive"
    sweeps: int = 0


# --- The rules, by definition (brute force; for reading and for the tests) -----------------


def tolerance(costs: np.ndarray) -> float:
    """The model's tolerance (docs/model.md, Equilibria) for ties and zero regret: 1e-12 · max(1, max |C|)."""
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


#: Sweeps allowed per best-response search (a sweep lets every robot respond once); in env
#: states the dynamics converge in 1-3 sweeps (measured; see docs/large_teams.md).
MAX_SWEEPS = 32

#: How a best-response search ended, by the compiled search's status code: every robot
#: already best-responding, a sweep that ended at an earlier sweep's profile, `MAX_SWEEPS`
#: reached, or a sweep that ended on another start's path (whose end it would repeat; only
#: with known paths, which `best_response_reference` has none of).
SEARCH_STATUS = ("converged", "cycle", "budget", "merged")


def best_response_reference(costs: np.ndarray, start: Profile, players: list[int] | None = None,
                            max_sweeps: int = MAX_SWEEPS) -> tuple[list[Profile], str]:
    """Best-response dynamics on a cost tensor, by definition.

    In each sweep the `players` (default all), in index order, each switch to their best action
    against the others' current ones; a player keeps its own action when that is within
    1e-12·max(1, its largest |cost| among the three) of the best, else takes the lowest-index
    best. Ends "converged" when a sweep changes nothing (the profile is then a pure
    equilibrium of the players' game), "cycle" when a sweep ends at a profile an earlier sweep
    ended at, "budget" after `max_sweeps`. Returns the profiles after each sweep, beginning
    with `start`, and how it ended."""
    c = np.asarray(costs, dtype=float)
    movers = range(c.shape[0]) if players is None else players
    d = list(start)
    path = [tuple(d)]
    for _ in range(max_sweeps):
        changed = False
        for i in movers:
            row = [c[(i,) + tuple(d[:i]) + (b,) + tuple(d[i + 1:])] for b in range(c.shape[1 + i])]
            best = min(row)
            if row[d[i]] <= best + _tolerance(max(abs(x) for x in row)):
                continue
            d[i] = row.index(best)
            changed = True
        path.append(tuple(d))
        if not changed:
            return path, "converged"
        if tuple(d) in path[:-1]:
            return path, "cycle"
    return path, "budget"


def nash_search_reference(costs: np.ndarray, starts: list[Profile], players: list[int] | None = None,
                          max_sweeps: int = MAX_SWEEPS) -> tuple[list[Profile], Profile, float]:
    """The best-response Nash rule, by definition: from each start, best-response dynamics;
    a converged end is kept, otherwise the least-regret profile of its path. The kept profiles
    with ρ <= tol are the equilibria found (sorted); the decision is Eq. 23 among them — or,
    when none was found, among the kept profiles of least regret (ρ <= min ρ + tol), as the
    exhaustive rule's fallback. Returns (equilibria found, decision, ε)."""
    c = np.asarray(costs, dtype=float)
    tol = tolerance(c)
    kept = []
    for start in starts:
        path, status = best_response_reference(c, start, players, max_sweeps)
        kept.append(path[-1] if status == "converged" else min(path, key=lambda d: regret_reference(c, d, players)))
    rho = {d: regret_reference(c, d, players) for d in kept}
    found = sorted(d for d in rho if rho[d] <= tol)
    if found:
        return found, select_reference(c, found, players), 0.0
    floor = min(rho.values())
    return [], select_reference(c, sorted(d for d in rho if rho[d] <= floor + tol), players), floor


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
    # writable, as the compiled rules' np.arange: one specialisation of the kernel for both
    chosen = np.array(tuple(range(n)) if players is None else tuple(players), dtype=np.int64)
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
    return int(flat[_best_column(c.reshape(c.shape[0], -1)[:, flat], players, tol)])


def _best_column(costs: np.ndarray, players: list[int] | None, tol: float) -> int:
    """Eq. 23 among the columns of costs (N, K) over `players` (default all), ties within
    `tol` → the first (columns are in ascending profile order); with one column or nobody to
    score, the first."""
    if costs.shape[1] == 1 or (players is not None and not players):
        return 0
    rows = costs if players is None else costs[players]
    return int(_kernels.best_scored(np.ascontiguousarray(rows), tol))  # C order: one specialisation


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


#: How the followers choose among their equilibria for a leader action ([resolved] in docs/model.md:
#: "leader", the strong Stackelberg reading; "eq23", the other reading of the paper).
FOLLOWER_TIES = ("leader", "eq23")


def stackelberg_details(costs: np.ndarray, leader: int, ties: str = "leader") -> Decision:
    """Strong Stackelberg decision with `leader` L (Eqs. 21-22, [resolved] in docs/model.md).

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


# --- Large teams: the same rules by best-response search (no 3^N tensor) -------------------
#
# Exact where it can be, a search where it must be: every profile returned as an equilibrium
# is checked exactly (each deciding robot's three costs through `model.deviation_costs`,
# ρ <= tol), but the equilibria are those the search *found* from a few starting profiles,
# so Eq. 23 selects among those rather than among all — the exhaustive rule's choice when
# the search finds it (measured in docs/large_teams.md). `nash_search_reference` is the
# definition; the loops are compiled in `baselines._kernels` (`search`, `coordinate_descent`).


def _game(state: GameState | PredictedGame) -> PredictedGame:
    if isinstance(state, PredictedGame):
        return state
    if not isinstance(state, GameState):
        raise ValueError(f"expected a GameState (env.unwrapped.game_state()), got {type(state).__name__}")
    return predicted_game(state)


def _check_sweeps(max_sweeps: object) -> int:
    if not is_integer(max_sweeps) or not 1 <= max_sweeps <= 10_000:
        raise ValueError(f"max_sweeps must be an integer in 1..10000, got {max_sweeps!r}")
    return int(max_sweeps)


def search_starts(game: PredictedGame, fixed: dict[int, int] | None = None,
                  previous: np.ndarray | None = None, first: np.ndarray | None = None) -> np.ndarray:
    """The starting profiles of a search, distinct, as rows (S, N): `first` (the Stackelberg
    followers' start: the Nash decision with the leader's action put in), the previous step's
    decision, all straight (action 1) and — when there is no `first` — each robot's
    individually best action against all-straight; the robots of `fixed` ({robot: action}, a
    Stackelberg leader) held at their actions."""
    n = game.predicted.shape[0]
    straight = np.ones(n, dtype=np.int64)
    for i, b in (fixed or {}).items():
        straight[i] = b
    rows = [p for p in (first, previous) if p is not None] + [straight]
    if first is None:
        rows.append(np.argmin(_kernels.deviation_costs(game.predicted, straight, *game[1:]), axis=1))
    starts = np.array(rows, dtype=np.int64)
    for i, b in (fixed or {}).items():
        starts[:, i] = b
    keep, seen = [], set()
    for k, row in enumerate(starts):  # first occurrences, in order
        if row.tobytes() not in seen:
            seen.add(row.tobytes())
            keep.append(k)
    return starts[keep]


def _search(game: PredictedGame, movers: np.ndarray, starts: np.ndarray, max_sweeps: int):
    """The kept profile of each start with its ρ and tol; the candidates (equilibria found, or
    the least-regret fallback) as sorted profiles with ε; the sweeps used."""
    kept, rho, tol, sweeps, _ = _kernels.search(game.predicted, movers, starts, *game[1:], max_sweeps)
    pure = rho <= tol
    chosen = pure if pure.any() else rho <= rho.min() + tol.max()
    candidates = sorted({tuple(int(x) for x in row) for row in kept[chosen]})
    eps = 0.0 if pure.any() else float(rho.min())
    return candidates, eps, int(sweeps.sum())


def _costs_of(game: PredictedGame, profiles: list[Profile]) -> np.ndarray:
    """I_i of each profile, (N, K) (a column per profile)."""
    return np.stack([_kernels.profile_costs(game.predicted, np.array(p, dtype=np.int64), *game[1:])
                     for p in profiles], axis=1)


def _eq23(costs: np.ndarray, players: list[int] | None) -> int:
    """`_best_column` with the tolerance of the candidates' own costs."""
    return _best_column(costs, players, _tolerance(float(np.abs(costs).max())))


def nash_search_details(state: GameState | PredictedGame, previous: object = None,
                        max_sweeps: int = MAX_SWEEPS) -> Decision:
    """The Nash decision for any N by best-response search (`nash_search_reference` is its
    definition): from `search_starts` (with the previous decision when given), each ending
    checked exactly; Eq. 23 among the equilibria found, or the least-regret profile found
    (`pure=False`, ε) when none was. O(S·sweeps·N²), no 3^N: `method="best_response"`."""
    game = _game(state)
    n = game.predicted.shape[0]
    prev = None if previous is None else check_profile(previous, n, "previous")
    movers = np.ones(n, dtype=np.bool_)
    candidates, eps, sweeps = _search(game, movers, search_starts(game, previous=prev), _check_sweeps(max_sweeps))
    costs = _costs_of(game, candidates)
    k = _eq23(costs, None)
    profile = candidates[k]
    rho, _ = _kernels.profile_regret(game.predicted, movers, np.array(profile, dtype=np.int64), *game[1:])
    return Decision(
        profile=profile, mode="nash", leader=None, equilibria=candidates, pure=eps == 0.0, epsilon=eps,
        costs=costs[:, k].copy(), i_max=float(costs[:, k].max()), regret=float(rho),
        method="best_response", sweeps=sweeps,
    )


def stackelberg_search_details(state: GameState | PredictedGame, leader: int, ties: str = "leader",
                               nash: Decision | None = None, previous: object = None,
                               max_sweeps: int = MAX_SWEEPS) -> Decision:
    """The strong Stackelberg decision for any N (the rule of docs/model.md, `stackelberg_details`), with the
    followers' equilibria under each leader action found by best-response search (starts: the
    Nash decision `nash` and the previous decision with the leader's action put in, all
    straight, individually best) and checked exactly over the followers."""
    if ties not in FOLLOWER_TIES:
        raise ValueError(f"ties must be one of {list(FOLLOWER_TIES)}, got {ties!r}")
    game = _game(state)
    n = game.predicted.shape[0]
    if isinstance(leader, bool) or not isinstance(leader, (int, np.integer)) or not 0 <= leader < n:
        raise ValueError(f"leader must be an integer robot index in [0, {n - 1}], got {leader!r}")
    leader = int(leader)
    prev = None if previous is None else check_profile(previous, n, "previous")
    first = None if nash is None else np.array(nash.profile, dtype=np.int64)
    max_sweeps = _check_sweeps(max_sweeps)
    followers = [i for i in range(n) if i != leader]
    movers = np.ones(n, dtype=np.bool_)
    movers[leader] = False
    best: tuple[float, Profile, list[Profile], float, np.ndarray] | None = None
    sweeps = 0
    for d_l in range(game.predicted.shape[1]):
        starts = search_starts(game, {leader: d_l}, prev, first)
        candidates, eps, used = _search(game, movers, starts, max_sweeps)
        sweeps += used
        costs = _costs_of(game, candidates)
        tol = _tolerance(float(np.abs(costs).max()))
        if ties == "leader":
            kept = np.flatnonzero(costs[leader] <= costs[leader].min() + tol)
            k = int(kept[_eq23(costs[:, kept], followers)])
        else:
            k = _eq23(costs, followers)
        if best is None or costs[leader, k] < best[0] - tol:
            best = (float(costs[leader, k]), candidates[k], candidates, eps, costs[:, k].copy())
    assert best is not None
    _, profile, candidates, eps, chosen = best
    rho, _ = _kernels.profile_regret(game.predicted, movers, np.array(profile, dtype=np.int64), *game[1:])
    return Decision(
        profile=profile, mode="stackelberg", leader=leader, equilibria=candidates, pure=eps == 0.0,
        epsilon=eps, costs=chosen, regret=float(rho), method="best_response", sweeps=sweeps,
    )


def switching_search_details(state: GameState | PredictedGame, threshold: float, leader: int | None = None,
                             ties: str = "leader", previous: object = None,
                             max_sweeps: int = MAX_SWEEPS) -> Decision:
    """Sec. 3.3 for any N (`switching_details` by search): the searched Nash decision unless
    its I_MAX >= `threshold`, then the searched Stackelberg decision with leader
    argmax_i I_i(S_N) (or `leader`)."""
    if not is_real(threshold) or math.isnan(threshold):
        raise ValueError(f"threshold must be a real number (±inf allowed), got {threshold!r}")
    game = _game(state)
    nash = nash_search_details(game, previous, max_sweeps)
    assert nash.i_max is not None
    if nash.i_max < threshold:
        return nash
    chosen = leader_of(nash) if leader is None else leader
    stackelberg = stackelberg_search_details(game, chosen, ties, nash, previous, max_sweeps)
    return replace(stackelberg, i_max=nash.i_max, sweeps=stackelberg.sweeps + nash.sweeps)


def team_optimum_search_details(state: GameState | PredictedGame, previous: object = None,
                                max_sweeps: int = MAX_SWEEPS) -> Decision:
    """The cooperative reference for any N by coordinate descent on Σ_i I_i from
    `search_starts`; the lowest total found (ties → smallest profile) is kept. `pure` says it
    is a verified local optimum (no single robot's change lowers the total by more than
    N·tol) — not necessarily the global one that `team_optimum_details` finds."""
    game = _game(state)
    n = game.predicted.shape[0]
    prev = None if previous is None else check_profile(previous, n, "previous")
    max_sweeps = _check_sweeps(max_sweeps)
    found: list[tuple[float, Profile, bool]] = []
    sweeps = 0
    for start in search_starts(game, previous=prev):
        d, total, used, converged = _kernels.coordinate_descent(game.predicted, start, *game[1:], max_sweeps)
        sweeps += int(used)
        found.append((float(total), tuple(int(x) for x in d), bool(converged)))
    low = min(t for t, _, _ in found)
    total, profile, converged = min((f for f in found if f[0] <= low + n * _tolerance(abs(low))), key=lambda f: f[1])
    movers = np.ones(n, dtype=np.bool_)
    rho, _ = _kernels.profile_regret(game.predicted, movers, np.array(profile, dtype=np.int64), *game[1:])
    costs = _costs_of(game, [profile])[:, 0]
    return Decision(
        profile=profile, mode="team_optimum", leader=None, equilibria=[profile], pure=converged,
        epsilon=0.0, costs=costs, regret=float(rho), method="best_response", sweeps=sweeps,
    )
