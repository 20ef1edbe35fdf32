"""The paper's estimation, prediction and cost model (Eqs. 4-18): the definitions.

This module is the single source of truth for the maths: the environment's reward and the
game-theoretic baselines both use it. Each function states one equation of Inujima et al.
(2014), cited by number, with the gaps the paper leaves resolved as in docs/model.md ([resolved]).
Units: metres, seconds, radians.

Read it top to bottom: what a robot knows (`GameState`), what it estimates (Eqs. 5-10),
where each action takes it (Eq. 11), the formation, the cost of one team configuration
(`cost_elements`, Eqs. 12-18) and the cost tensor over every joint action
(`cost_tensor_reference`). The env and the baselines call the compiled forms of the loops —
`predict_positions`, `cost_terms`, `cost_tensor` (kernels in `_kernels`) — which are tested
equal to these definitions.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import _kernels
from .params import Params

#: Angular-velocity choices of Eq. 8 [rad/s], indexed by the action d in {0, 1, 2}.
OMEGAS = np.array([-np.pi / 6, 0.0, np.pi / 6])
#: Number of actions per robot (the compiled loops' constant).
N_ACTIONS = _kernels.N_ACTIONS
#: Floor on distances inside I1 (Eq. 15), so that the inverse stays finite.
EPS_DISTANCE = _kernels.EPS_DISTANCE
#: Displacement below which Eq. 7's route direction falls back to the true heading [m].
MIN_DISPLACEMENT = 1e-9
#: Largest team for which the full cost tensor (3^N joint actions) is built.
MAX_TENSOR_ROBOTS = 10
_FLOAT64 = np.dtype(float)


def _norm(v: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis of length 2."""
    return np.hypot(v[..., 0], v[..., 1])


@dataclass(frozen=True, eq=False)
class GameState:
    """What every robot knows at t_n (the camera model of docs/model.md), as read-only arrays.

    Attributes:
        positions: p_i(t_n), shape (N, 2) [m].
        prev_positions: p_i(t_{n-1}), shape (N, 2) [m].
        headings: true headings θ_i(t_n), shape (N,) [rad].
        prev_v: v_i(t_{n-1}), shape (N,) [m/s].
        prev_omega: ω_i(t_{n-1}), shape (N,) [rad/s].
        target: g(t_n), shape (2,) [m].
        prev_target: g(t_{n-1}), shape (2,) [m].
        target_heading: direction of the target's current route leg [rad].
        obstacles: o_k, shape (M, 2) [m].
        params: the Table 1 parameters.
        formation_offsets: f_i in the target's frame (x forward), shape (N, 2) [m].
        iref3: Iref3_i, shape (N,) [m].
    """

    positions: np.ndarray
    prev_positions: np.ndarray
    headings: np.ndarray
    prev_v: np.ndarray
    prev_omega: np.ndarray
    target: np.ndarray
    prev_target: np.ndarray
    target_heading: float
    obstacles: np.ndarray
    params: Params
    formation_offsets: np.ndarray
    iref3: np.ndarray

    def __post_init__(self) -> None:
        for name in (
            "positions", "prev_positions", "headings", "prev_v", "prev_omega",
            "target", "prev_target", "obstacles", "formation_offsets", "iref3",
        ):
            value = getattr(self, name)
            if type(value) is np.ndarray and value.dtype is _FLOAT64 and not value.flags.writeable:
                continue  # already a frozen float array: share it
            arr = np.array(value, dtype=float)
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "target_heading", float(self.target_heading))

    @property
    def n_robots(self) -> int:
        return self.positions.shape[0]

    @property
    def estimates(self) -> Estimates:
        """`estimate(self)`, computed on first use and kept (the state is frozen; so are the
        arrays), so that the env, the observations and a policy share one computation."""
        cached = self.__dict__.get("_estimates")
        if cached is None:
            cached = estimate(self)
            for value in cached:
                if isinstance(value, np.ndarray):
                    value.flags.writeable = False
            object.__setattr__(self, "_estimates", cached)
        return cached


# --- Estimation and prediction (Eqs. 4-12) -------------------------------------------------


def team_centre(positions: np.ndarray) -> np.ndarray:
    """Eqs. 4 and 12: the mean of robot positions over the robot axis (-2), shape (..., 2)."""
    return positions.sum(axis=-2) / positions.shape[-2]


def target_velocity(target: np.ndarray, prev_target: np.ndarray, dt: float) -> np.ndarray:
    """Eq. 5: the target's velocity estimated by a finite difference, shape (2,) [m/s]."""
    return (np.asarray(target) - np.asarray(prev_target)) / dt


def predict_target(target: np.ndarray, prev_target: np.ndarray) -> np.ndarray:
    """Eq. 6: the target one control period ahead, ĝ = g(t_n) + (g(t_n) − g(t_{n−1})), (2,)."""
    target = np.asarray(target)
    return 2.0 * target - np.asarray(prev_target)


def route_directions(
    positions: np.ndarray, prev_positions: np.ndarray, headings: np.ndarray
) -> np.ndarray:
    """Eq. 7: Θ_i = atan2 of p_i(t_n) − p_i(t_{n−1}), shape (N,) [rad].

    [resolved] A displacement shorter than `MIN_DISPLACEMENT` has no direction; the robot's
    true heading is used instead.
    """
    delta = np.asarray(positions) - np.asarray(prev_positions)
    moved = _norm(delta) >= MIN_DISPLACEMENT
    # C's atan2 (math.atan2), as compiled code has it: numpy's vectorised arctan2 can differ in the last bit
    angles = np.array([math.atan2(y, x) for x, y in delta.tolist()])
    return angles if moved.all() else np.where(moved, angles, headings)


def commanded_speed(
    positions: np.ndarray, predicted_target: np.ndarray, target_speed: float, params: Params
) -> np.ndarray:
    """Eqs. 9-10: translational speed v_i(t_n), shape (N,) [m/s].

    `v = kf·|v_g| + (l_i − Dr)/(km·Dr)·kp·vmax` with `l_i = |ĝ − p_i(t_n)|`, limited to
    `[0, vmax]` ([resolved] the lower bound is the model's).
    """
    distance = _norm(np.asarray(predicted_target) - np.asarray(positions))
    p = params
    gain = p.kp * p.vmax / (p.km * p.Dr)  # = kp·vmax/(km·Dr), folded so Eq. 9 is one line
    raw = distance * gain + (p.kf * target_speed - p.Dr * gain)
    return np.minimum(np.maximum(raw, 0.0), p.vmax)


def slot_heading(anchor: np.ndarray, target: np.ndarray, fallback: float) -> float:
    """[resolved] Direction of `anchor − target` [rad], or `fallback` when they coincide."""
    dx, dy = (np.asarray(anchor) - np.asarray(target)).tolist()
    if np.hypot(dx, dy) < MIN_DISPLACEMENT:
        return float(fallback)
    return math.atan2(dy, dx)


def formation_slots(anchor: np.ndarray, heading: float, offsets: np.ndarray) -> np.ndarray:
    """[resolved] Desired slots p'_i = anchor + R(heading)·f_i, shape (N, 2) [m]."""
    # R(heading)·f written out: one rounding per product and sum, as the batched engine's
    # compiled form computes it (numpy's complex product rounds differently)
    c, s = math.cos(heading), math.sin(heading)
    f = np.asarray(offsets, dtype=float)
    turned = np.stack([f[:, 0] * c - f[:, 1] * s, f[:, 0] * s + f[:, 1] * c], axis=-1)
    return np.asarray(anchor) + turned


#: Radius of the default formation's N-gon (docs/model.md: 0.78 m), and of its first ring for large teams.
FORMATION_RADIUS = 0.78
#: Spacing of the rings of a large team's default formation beyond the minimal slot gap [m]:
#: room for the evaluation's start jitter (`init_noise` 0.05 m) between neighbours.
RING_MARGIN = 0.1


def default_formation(n_robots: int, min_gap: float, radius: float = FORMATION_RADIUS) -> np.ndarray:
    """[resolved] The default offsets for any N, (N, 2): the default N-gon of `radius` while its
    neighbouring slots are at least `min_gap` apart (N <= 27 with Table 1's Dr = 0.09 and
    min_gap = 2·Dr + 1 mm); above, concentric rings of radius r, r + s, r + 2s, … with
    s = min_gap + `RING_MARGIN`, each filled in turn with as many robots as fit s apart, the
    last with the rest, evenly spaced, robot 0 behind the target on the first ring (N = 64:
    rings of 17, 23 and 24 robots, the outer at 1.34 m)."""
    if n_robots <= 1 or 2 * radius * math.sin(math.pi / n_robots) >= min_gap:
        return polygon_formation(n_robots, radius)
    spacing = min_gap + RING_MARGIN
    rings, left, r = [], n_robots, radius
    while left:
        fits = int(math.pi / math.asin(min(1.0, spacing / (2 * r))))
        rings.append(polygon_formation(min(fits, left), r))
        left -= min(fits, left)
        r += spacing
    return np.vstack(rings)


def polygon_formation(n_robots: int, radius: float = FORMATION_RADIUS) -> np.ndarray:
    """[resolved] Default offsets: a regular N-gon around the target, robot 0 behind, (N, 2).

    `f_i = r·(cos(π + 2πi/N), sin(π + 2πi/N))` in the target's frame (x forward) [m].
    """
    angles = np.pi + 2.0 * np.pi * np.arange(n_robots) / n_robots
    return radius * np.stack([np.cos(angles), np.sin(angles)], axis=-1)


class Estimates(NamedTuple):
    """What every robot derives from a `GameState` before deciding (Eqs. 5-10, slots)."""

    predicted_target: np.ndarray  #: ĝ, Eq. 6, shape (2,) [m]
    target_speed: float  #: |v_g|, Eq. 5 [m/s]
    speed: np.ndarray  #: v_i(t_n), Eqs. 9-10, shape (N,) [m/s]
    route_direction: np.ndarray  #: Θ_i, Eq. 7, shape (N,) [rad]
    slots: np.ndarray  #: p'_i about ĝ ([resolved]), shape (N, 2) [m]


def estimate(state: GameState) -> Estimates:
    """Eqs. 5-10 and the formation slots about the predicted target, for one state."""
    p = state.params
    g_hat = predict_target(state.target, state.prev_target)
    v_g = target_velocity(state.target, state.prev_target, p.dt)
    target_speed = float(np.hypot(v_g[0], v_g[1]))  # C's hypot, as compiled code has it (not math.hypot's)
    heading = slot_heading(g_hat, state.target, state.target_heading)
    return Estimates(
        predicted_target=g_hat,
        target_speed=target_speed,
        speed=commanded_speed(state.positions, g_hat, target_speed, p),
        route_direction=route_directions(state.positions, state.prev_positions, state.headings),
        slots=formation_slots(g_hat, heading, state.formation_offsets),
    )


def predicted_positions_reference(state: GameState) -> np.ndarray:
    """Eq. 11: each robot's position after one period for each action, shape (N, 3, 2) [m].

    With `a = Θ_i + ω_i(t_{n−1})·T0`, the previous command acts for T0 and then the new speed
    v_i(t_n) (Eq. 9) with ω_d for dt − T0:
    `p̂_{i,d} = p_i + v_i(t_{n−1})·T0·(cos a, sin a) + v_i(t_n)·(dt−T0)·(cos(a + ω_d(dt−T0)), sin(…))`.
    """
    est, p = state.estimates, state.params
    tail = p.dt - p.T0
    a = est.route_direction + state.prev_omega * p.T0
    after_delay = state.positions + (state.prev_v * p.T0)[:, None] * np.stack([np.cos(a), np.sin(a)], axis=-1)
    b = a[:, None] + OMEGAS[None, :] * tail  # (N, 3)
    return after_delay[:, None, :] + (est.speed * tail)[:, None, None] * np.stack([np.cos(b), np.sin(b)], axis=-1)


def predict_positions(state: GameState, estimates: Estimates | None = None) -> np.ndarray:
    """`predicted_positions_reference`, compiled (`_kernels.predict_positions`), (N, 3, 2)."""
    est = state.estimates if estimates is None else estimates
    p = state.params
    return _kernels.predict_positions(
        state.positions, est.route_direction, state.prev_v, state.prev_omega, est.speed, OMEGAS, p.T0, p.dt
    )


# --- Costs (Eqs. 13-18) ---------------------------------------------------------------------


def cost_elements(
    robots: np.ndarray, target: np.ndarray, obstacles: np.ndarray, slots: np.ndarray, iref3: np.ndarray,
    gaps: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Eqs. 15-18: the four cost elements of every robot for one team configuration, (N, 4).

    Args:
        robots: the robots' positions q_j, shape (N, 2) [m].
        target: the target point the costs refer to (ĝ when predicting), shape (2,).
        obstacles: obstacle centres, shape (M, 2) (M may be 0).
        slots: desired formation slots p'_i, shape (N, 2).
        iref3: Iref3_i, shape (N,).
        gaps: subtracted from the robot-robot, robot-target and robot-obstacle distances in
            I1 (`i1_gaps`: zeros for the default centre distances, the radii for surface gaps).

    Returns (I1, I2, I3, I4) per robot, with c the team centre (Eq. 12):
    I1 = 1 / max(ε, min distance to another robot, an obstacle or the target) (Eq. 15),
    I2 = |q_i − c| (Eq. 16), I3 = ||c − g| − Iref3_i| (Eq. 17), I4 = |q_i − p'_i| (Eq. 18).
    """
    q = np.asarray(robots, dtype=float)
    n = q.shape[0]
    c = team_centre(q)
    to_robots = _norm(q[:, None, :] - q[None, :, :]) - gaps[0] + np.where(np.eye(n, dtype=bool), np.inf, 0.0)
    statics = np.vstack([np.reshape(target, (1, 2)), np.reshape(obstacles, (-1, 2))])
    static_gaps = np.array([gaps[1]] + [gaps[2]] * (len(statics) - 1))
    to_statics = _norm(q[:, None, :] - statics[None, :, :]) - static_gaps
    nearest = np.minimum(to_robots.min(axis=1), to_statics.min(axis=1))
    return np.stack([
        1.0 / np.maximum(EPS_DISTANCE, nearest),  # I1, Eq. 15
        _norm(q - c),  # I2, Eq. 16
        np.abs(_norm(c - target) - iref3),  # I3, Eq. 17
        _norm(q - slots),  # I4, Eq. 18
    ], axis=1)


def i1_gaps(params: Params) -> np.ndarray:
    """What I1 (Eq. 15) subtracts from the robot-robot, robot-target and robot-obstacle
    distances: zeros for the default centre distances ([resolved]), the sums of the radii (2·Dr,
    2·Dr, Dr + obstacle radius) for the other reading, surface gaps (`Params.I1_distance`)."""
    if params.I1_distance == "surface":
        return np.array([2 * params.Dr, 2 * params.Dr, params.Dr + params.obstacle_radius])
    return _CENTRE_GAPS


_CENTRE_GAPS = np.zeros(3)
_CENTRE_GAPS.flags.writeable = False


def weighted_cost(terms: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Eq. 14: I_i = Σ_k K_k,i · I_k,i, for terms (..., N, 4) and weights (N, 4) → (..., N)."""
    return (terms * weights).sum(axis=-1)


def cost_tensor_reference(state: GameState) -> np.ndarray:
    """Eq. 13 over every joint action: C[i, d_1, …, d_N] = I_i(d), shape (N, 3, …, 3).

    For each joint action d the robots are put at their predicted positions q_j = p̂_{j,d_j}
    (Eq. 11) and each robot's cost is Eq. 14 of `cost_elements` about the predicted target ĝ
    and the slots about ĝ. A plain loop over the 3^N joint actions: `cost_tensor` is its
    compiled form."""
    n = state.n_robots
    est = state.estimates
    q = predicted_positions_reference(state)
    weights, gaps = state.params.weights(n), tuple(i1_gaps(state.params))
    out = np.empty((n,) + (N_ACTIONS,) * n)
    for d in itertools.product(range(N_ACTIONS), repeat=n):
        team = q[np.arange(n), list(d)]
        terms = cost_elements(team, est.predicted_target, state.obstacles, est.slots, state.iref3, gaps)
        out[(slice(None),) + d] = weighted_cost(terms, weights)
    return out


def cost_terms(
    robots: np.ndarray,
    target: np.ndarray,
    obstacles: np.ndarray,
    slots: np.ndarray,
    iref3: np.ndarray,
    gaps: np.ndarray = _CENTRE_GAPS,
) -> np.ndarray:
    """`cost_elements` for a batch of K team configurations, compiled: robots (K, N, 2) →
    (K, N, 4) holding (I1, I2, I3, I4) per configuration and robot."""
    robots = np.ascontiguousarray(robots, dtype=float)
    obstacles = np.ascontiguousarray(obstacles, dtype=float).reshape(-1, 2)
    terms = np.empty(robots.shape[:2] + (4,))
    _kernels.cost_terms(robots, np.asarray(target, dtype=float), obstacles, np.asarray(slots, dtype=float),
                        np.asarray(iref3, dtype=float), np.asarray(gaps, dtype=float), terms)
    return terms


def cost_tensor(state: GameState) -> np.ndarray:
    """`cost_tensor_reference`, compiled (`_kernels.joint_costs`): C of shape (N, 3, …, 3)."""
    n = state.n_robots
    if not 1 <= n <= MAX_TENSOR_ROBOTS:
        raise ValueError(
            f"cost_tensor supports 1..{MAX_TENSOR_ROBOTS} robots (3^N joint actions), got N={n}"
        )
    est = state.estimates
    q = predict_positions(state, est)
    costs = _kernels.joint_costs(q, state.obstacles, est.predicted_target, est.slots, state.iref3,
                                 state.params.weights(n), i1_gaps(state.params))
    return costs.reshape((n,) + (N_ACTIONS,) * n)


def check_profile(profile: object, n_robots: int, name: str = "profile") -> np.ndarray:
    """A joint action as an int64 array (N,) of actions in {0, 1, 2}; ValueError otherwise."""
    try:
        p = np.asarray(profile)
    except (TypeError, ValueError):
        p = np.asarray(None)
    if p.shape != (n_robots,) or not np.issubdtype(p.dtype, np.integer):
        raise ValueError(f"{name} must be {n_robots} integer actions in {{0, 1, 2}} (one per robot), got {profile!r}")
    if p.min() < 0 or p.max() >= N_ACTIONS:
        raise ValueError(f"{name} actions must be in {{0, 1, 2}}, got {profile!r}")
    return np.ascontiguousarray(p, dtype=np.int64)


def profile_costs_reference(state: GameState, profile: tuple[int, ...]) -> np.ndarray:
    """Every robot's cost I_i(d) for one joint action d (Eqs. 11-18), shape (N,): the
    definition — `cost_elements` of the team at its predicted positions — with no 3^N."""
    est, n = state.estimates, state.n_robots
    team = predicted_positions_reference(state)[np.arange(n), list(profile)]
    terms = cost_elements(team, est.predicted_target, state.obstacles, est.slots, state.iref3,
                          tuple(i1_gaps(state.params)))
    return weighted_cost(terms, state.params.weights(n))


class PredictedGame(NamedTuple):
    """What every predicted cost I_i(d) depends on, prepared once per state (Eqs. 5-11) so
    that the profile-wise kernels — here and in `baselines.equilibria`'s search — take it as is."""

    predicted: np.ndarray  #: p̂_{i,d}, Eq. 11, shape (N, 3, 2) [m]
    obstacles: np.ndarray  #: o_k, (M, 2) [m]
    predicted_target: np.ndarray  #: ĝ, (2,) [m]
    slots: np.ndarray  #: p'_i about ĝ, (N, 2) [m]
    iref3: np.ndarray  #: Iref3_i, (N,) [m]
    weights: np.ndarray  #: K1..K4 per robot, (N, 4)
    gaps: np.ndarray  #: Eq. 15's gaps (robot, target, obstacle) [m]


def predicted_game(state: GameState) -> PredictedGame:
    """The arrays of `PredictedGame` for one state."""
    est = state.estimates
    return PredictedGame(predict_positions(state, est), state.obstacles, est.predicted_target, est.slots,
                         state.iref3, state.params.weights(state.n_robots), i1_gaps(state.params))


def profile_costs(state: GameState, profile: object) -> np.ndarray:
    """`profile_costs_reference`, compiled: I_i(d) for every robot, (N,) — equal to
    `cost_tensor(state)[(slice(None),) + d]` where the tensor exists, and O(N²) for any N."""
    d = check_profile(profile, state.n_robots)
    game = predicted_game(state)
    return _kernels.profile_costs(game.predicted, d, *game[1:])


def deviation_costs(state: GameState, profile: object) -> np.ndarray:
    """Robot i's cost for each of its actions b with the others held at `profile`, (N, 3):
    `out[i, b] = I_i(b, d_−i)`, equal to the matching entries of `cost_tensor`. A profile is a
    pure Nash equilibrium when `out[i, d_i] <= min_b out[i, b] + tol` for every i. O(N²)."""
    d = check_profile(profile, state.n_robots)
    game = predicted_game(state)
    return _kernels.deviation_costs(game.predicted, d, *game[1:])


def realised_slots(state: GameState) -> np.ndarray:
    """[resolved] Formation slots about the real target with its route heading, (N, 2) [m]."""
    return formation_slots(state.target, state.target_heading, state.formation_offsets)


def realised_slots_of_worlds(targets: np.ndarray, headings: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """`realised_slots` of B worlds at once from their targets (B, 2) and route headings (B,),
    (B, N, 2): `formation_slots`' operations (C's cos and sin per world, the rotation written
    out), so the same bits."""
    return np.asarray(targets)[:, None, :] + formation_turns_of_worlds(headings, offsets)


def formation_turns_of_worlds(headings: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """The formation offsets (N, 2) turned by each world's route heading (B,), (B, N, 2): the
    slots' part that changes only at a route's corners."""
    c = np.array([math.cos(h) for h in np.asarray(headings).tolist()])[:, None]
    s = np.array([math.sin(h) for h in np.asarray(headings).tolist()])[:, None]
    f = np.asarray(offsets, dtype=float)
    return np.stack([f[:, 0] * c - f[:, 1] * s, f[:, 0] * s + f[:, 1] * c], axis=-1)


class SlotsOfWorlds:
    """`realised_slots_of_worlds` step after step, each world's turned offsets kept until its
    route heading changes (a corner): the same bits at a fifth of the time (B = 11)."""

    def __init__(self, offsets: np.ndarray) -> None:
        self.offsets = np.asarray(offsets, dtype=float)
        self._headings: np.ndarray | None = None  # with `_turns`, set at the first call
        self._turns: np.ndarray | None = None

    def __call__(self, targets: np.ndarray, headings: np.ndarray) -> np.ndarray:
        h = np.asarray(headings, dtype=float)
        if self._headings is None or self._headings.shape != h.shape:
            self._headings, self._turns = h.copy(), formation_turns_of_worlds(h, self.offsets)
        else:
            changed = np.flatnonzero(h != self._headings)  # NaN != NaN: such a world every step
            if changed.size:
                self._headings[changed] = h[changed]
                self._turns[changed] = formation_turns_of_worlds(h[changed], self.offsets)
        return np.asarray(targets)[:, None, :] + self._turns


def realised_cost_terms(state: GameState) -> np.ndarray:
    """[resolved] The four cost elements on the real positions (the reward's basis), (N, 4)."""
    # the state's arrays are C-contiguous floats already: straight to the kernel (every step)
    terms = np.empty((1, state.n_robots, 4))
    _kernels.cost_terms(state.positions[None], state.target, state.obstacles, realised_slots(state), state.iref3,
                        i1_gaps(state.params), terms)
    return terms[0]


def realised_costs(state: GameState) -> np.ndarray:
    """[resolved] I_i evaluated on the real state (reward_i = −I_i), shape (N,)."""
    return weighted_cost(realised_cost_terms(state), state.params.weights(state.n_robots))
