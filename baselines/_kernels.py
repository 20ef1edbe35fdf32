"""Compiled (numba) loops of the equilibrium rules: regrets over all profiles, the candidate
set, the Eq. 23 scores, and the whole Nash decision in one call.

`baselines.equilibria` states the rules and calls these; each result is tested equal to the
brute-force definitions there (`regret_reference`, `nash_reference`, ...). Profiles are
flattened in C order: `c` has shape (N, F) with F = A_1·…·A_N.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def regrets(c: np.ndarray, shape: np.ndarray, players: np.ndarray) -> np.ndarray:  # pragma: no cover
    """ρ(d) over the flattened profiles; `shape` holds the action counts, `players` the
    (valid, checked by the caller) players whose deviations count.

    For player i, the profiles that differ only in d_i lie `stride` apart in the flat order,
    so each such line of A_i profiles is visited once: its minimum, then the gaps to it. The
    env's case A = 3 is unrolled (40 % faster than the general loop)."""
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
                if a == 3:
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


@njit(cache=True, nogil=True)
def candidates(rho: np.ndarray, tol: float) -> tuple[np.ndarray, float]:  # pragma: no cover
    """Pure equilibria (ρ <= tol), or the minimal-regret profiles when none exists
    ([resolved]): a boolean mask and ε (0 when a pure equilibrium exists)."""
    best = rho.min()
    if best <= tol:
        return rho <= tol, 0.0
    return rho <= best + tol, best


@njit(cache=True, nogil=True)
def selection_scores(c: np.ndarray) -> np.ndarray:  # pragma: no cover
    """Eqs. 23-24 over flattened profiles: Σ_i (I_i + |I_i − mean_j I_j|), c (P, F) → (F,)."""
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


@njit(cache=True, nogil=True)
def best_scored(c: np.ndarray, tol: float) -> int:  # pragma: no cover
    """Index of the smallest Eq. 23 score among the columns of c (P, K); ties within `tol`
    go to the first (the lexicographically smallest profile, as columns are ascending)."""
    scores = selection_scores(c)
    best = scores.min()
    for k in range(scores.shape[0]):
        if scores[k] <= best + tol:
            return k
    return 0


@njit(cache=True, nogil=True)
def nash(c: np.ndarray, shape: np.ndarray, tol: float):  # pragma: no cover
    """The Nash decision on flattened profiles c (N, F) in one compiled call: (chosen flat
    index, ε, candidate flat indices ascending, ρ per profile). Scores only the candidates,
    and skips scoring when there is one."""
    rho = regrets(c, shape, np.arange(c.shape[0]))
    mask, eps = candidates(rho, tol)
    found = np.flatnonzero(mask)
    choice = found[0] if len(found) == 1 else found[best_scored(c[:, found], tol)]
    return choice, eps, found, rho
