"""Pure-strategy equilibria of the robots' cost game (Eqs. 19-24), in numpy; the two loops
over all profiles (regrets, selection scores) are compiled with numba.

A game is a cost tensor `C` of shape (N, A, …, A) (A = 3 actions in the env, any A >= 1
works here): `C[i, d_1, …, d_N]` is robot i's cost for the joint action d. Lower is better.
Rules, including the resolved gaps (fallback, tie-breaks, strong Stackelberg), follow
SPEC.md, "Equilibria".
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
from numba import njit

#: Largest team handled (3^10 = 59,049 joint actions).
MAX_PLAYERS = 10

Profile = tuple[int, ...]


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
    """`_check` and `tolerance` from one pass for the extremes (NaN and ±inf show in them)."""
    c = np.asarray(costs, dtype=float)
    if c.ndim >= 2 and c.size:
        hi, lo = float(c.max()), float(c.min())
        if math.isfinite(hi) and math.isfinite(lo):
            _check_shape(c)
            return c, _tolerance(max(hi, -lo))
    return _check(c), 0.0  # raises with the precise message


def tolerance(costs: np.ndarray) -> float:
    """SPEC's tolerance for ties and zero regret: 1e-12 · max(1, max |C|)."""
    return _tolerance(float(np.max(np.abs(costs))))


def _tolerance(largest_magnitude: float) -> float:
    return 1e-12 * max(1.0, largest_magnitude)


def regrets(costs: np.ndarray, players: list[int] | None = None) -> np.ndarray:
    """Regret ρ(d) = max_i [I_i(d) − min_b I_i(b, d_−i)] of every profile, shape (A, …, A).

    Args:
        costs: cost tensor (N, A, …, A).
        players: the players whose deviations count (default all); others are held fixed.
    """
    return _regrets(_check(costs), players)


def _regrets(c: np.ndarray, players: list[int] | None = None) -> np.ndarray:
    """`regrets` on an already validated tensor (the decision rules validate once)."""
    n = c.shape[0]
    shape = c.shape[1:]
    chosen = _int_array(tuple(range(n)) if players is None else tuple(int(i) for i in players))
    return _regrets_kernel(np.ascontiguousarray(c).reshape(n, -1), _int_array(shape), chosen).reshape(shape)


@lru_cache(maxsize=256)
def _int_array(values: tuple[int, ...]) -> np.ndarray:
    out = np.array(values, dtype=np.int64)
    out.flags.writeable = False
    return out


@njit(cache=True, nogil=True)
def _regrets_kernel(c: np.ndarray, shape: np.ndarray, players: np.ndarray) -> np.ndarray:  # pragma: no cover
    """ρ over the flattened profiles: c (N, F) in C order, shape (N,) action counts.

    For player i, the profiles that differ only in d_i lie `stride` apart in the flat order,
    so each such line of A_i profiles is visited once: its minimum, then the gaps to it."""
    n, total = c.shape
    rho = np.zeros(total)
    for i in players:
        row = c[i]
        a = shape[i]
        stride = 1
        for k in range(i + 1, n):
            stride *= shape[k]
        for start in range(0, total, stride * a):
            for base in range(start, start + stride):
                if a == 3:  # the env's case, unrolled: 40 % faster
                    x0, x1, x2 = row[base], row[base + stride], row[base + 2 * stride]
                    best = min(x0, min(x1, x2))
                    rho[base] = max(rho[base], x0 - best)
                    rho[base + stride] = max(rho[base + stride], x1 - best)
                    rho[base + 2 * stride] = max(rho[base + 2 * stride], x2 - best)
                    continue
                best = row[base]
                for t in range(1, a):
                    best = min(best, row[base + t * stride])
                for t in range(a):
                    rho[base + t * stride] = max(rho[base + t * stride], row[base + t * stride] - best)
    return rho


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


@njit(cache=True, nogil=True)
def _candidates(rho: np.ndarray, tol: float) -> tuple[np.ndarray, float]:  # pragma: no cover
    """Pure equilibria, or the minimal-regret profiles when none exists ([resolved]).

    Returns a boolean mask of candidates and ε (0 when a pure equilibrium exists)."""
    best = rho.min()
    if best <= tol:
        return rho <= tol, 0.0
    return rho <= best + tol, best


@njit(cache=True, nogil=True)
def _nash_kernel(c: np.ndarray, shape: np.ndarray, tol: float):  # pragma: no cover - compiled; tested
    """The Nash decision on flattened profiles c (N, F): (chosen flat index, ε, candidate
    flat indices ascending, ρ per profile) — `nash_details` in one compiled call."""
    rho = _regrets_kernel(c, shape, np.arange(c.shape[0]))
    mask, eps = _candidates(rho, tol)
    candidates = np.flatnonzero(mask)
    choice = candidates[0] if len(candidates) == 1 else candidates[_best_scored(c[:, candidates], tol)]
    return choice, eps, candidates, rho


def selection_scores(costs: np.ndarray, players: list[int] | None = None) -> np.ndarray:
    """Eqs. 23-24: Σ_i (I_i + |I_i − mean_j I_j|) over `players` for every profile, (A, …, A)."""
    c = np.asarray(costs, dtype=float)
    sub = c if players is None else c[players]
    return _scores_kernel(np.ascontiguousarray(sub).reshape(len(sub), -1)).reshape(sub.shape[1:])


@njit(cache=True, nogil=True)
def _best_scored(c: np.ndarray, tol: float) -> int:  # pragma: no cover - compiled; tested
    """Index of the smallest Eq. 23 score among the columns of c (P, K); ties within `tol`
    go to the first."""
    scores = _scores_kernel(c)
    best = scores.min()
    for k in range(scores.shape[0]):
        if scores[k] <= best + tol:
            return k
    return 0


@njit(cache=True, nogil=True)
def _scores_kernel(c: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled; tested
    """`selection_scores` over flattened profiles: c (P, F) → (F,)."""
    p, total = c.shape
    out = np.zeros(total)
    for f in range(total):
        mean = 0.0
        for i in range(p):
            mean += c[i, f]
        mean /= p
        for i in range(p):
            out[f] += c[i, f] + abs(c[i, f] - mean)
    return out


def _select_among(c: np.ndarray, flat: np.ndarray, tol: float, players: list[int] | None = None) -> int:
    """`_select` with the Eq. 23 scores computed only for the candidates: `flat` holds their
    flat indices (ascending) into the profiles of the cost tensor c (N, ...)."""
    if len(flat) == 1 or (players is not None and not players):
        return int(flat[0])  # a single candidate, or nobody to score: the smallest candidate
    rows = c.reshape(c.shape[0], -1) if players is None else c.reshape(c.shape[0], -1)[players]
    return int(flat[_best_scored(rows[:, flat], tol)])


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
    c, tol = _checked(costs)
    shape = c.shape[1:]
    flat_costs = np.ascontiguousarray(c).reshape(c.shape[0], -1)
    flat, eps, candidates, rho = _nash_kernel(flat_costs, _int_array(shape), tol)
    chosen = flat_costs[:, flat].copy()
    return Decision(
        profile=_unravel([flat], shape)[0], mode="nash", leader=None,
        equilibria=_unravel(candidates, shape), pure=eps == 0.0, epsilon=float(eps),
        costs=chosen, i_max=float(chosen.max()), regret=float(rho[flat]),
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
        rho_l = np.atleast_1d(rho[index])  # 0-d when the leader plays alone
        mask, eps = _candidates(rho_l, tol)
        cost_l = c[leader][index]
        min_cost = np.where(mask, cost_l, np.inf).min()
        keep = mask & (cost_l <= min_cost + tol)
        flat = _select_among(c[(slice(None),) + index], np.flatnonzero(keep), tol, followers)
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
    c, tol = _checked(costs)
    total = c.sum(axis=0)
    flat = _select(total, np.ones(total.shape, dtype=bool), tol * c.shape[0])
    profile = _unravel(np.array([flat]), total.shape)[0]
    rho = _regrets(c)
    return Decision(
        profile=profile, mode="team_optimum", leader=None, equilibria=[profile], pure=True,
        epsilon=0.0, costs=_costs_at(c, profile), regret=float(rho[profile]),
    )
