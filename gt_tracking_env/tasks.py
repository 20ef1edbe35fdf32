"""Tasks: how the parameters and the formation follow from the team size N.

- "paper" (default): Table 1's parameters and the default formation (`model.default_formation`)
  for every N, as the paper's model has them.
- "large_team": the paper's task below `SCALED_FROM` robots; from there on the rules below,
  each one undoing a way in which the paper's model changes with N (measured in
  docs/large_teams.md, "Why the formation breaks"):

  1. I2 and I3 act through the team centre, which a robot moves by 1/N of its own move: the
     pull towards the centre grows as K2·(1 − 1/N) and the pull of the target on the team (I3)
     falls as K3/N. K2 is scaled by (1 − 1/3)/(1 − 1/N) and K3 by N/3, so both act on each
     robot as they do at N = 3.
  2. Eq. 15's I1 sees only the nearest thing. On an N-gon from N = 6 the neighbours are at
     least as near as the target (2·sin(π/N) ≤ 1), so nothing in I1 pushes a robot out from
     the target any more; at N = 3 that push, K1/r² at the slot radius r, is what holds the
     robots on their slots against I2. K4 gets it added, and is doubled besides
     (`K4_FACTOR`): 2·K4 + K1/r². The doubling is measured, not derived: with K4 + K1/r²
     alone a robot of one episode in ten still fell behind at N = 32 and two at N = 64 (the
     nearest neighbour, 0.25-0.4 m away, is what I1 then pushes against); K4 × 1.25, 1.5, 1.75
     and 2 were tried on the study's seeds 0-9 and 2 is the smallest that lost no step at
     N = 16, 32 and 64, then checked on seeds 10-19 (docs/large_teams.md).
  3. Eq. 9's speed rises with the distance to the target only: a robot ahead of the target
     that is pushed inside l* (where Eq. 9 gives the target's speed; 0.67 m with Table 1) is
     slower than the target and falls onto it — from N = 6 a slot lies within 30° of straight
     ahead, and a crowded ring squeezes its front robots to 0.3-0.4 m from the target. kp is
     tripled (l* 0.28 m), so that they stay faster than the target there (doubled, l* = 0.38 m,
     left a robot behind in 1 of 10 episodes at N = 16).
  4. Large teams' rings are spaced for neighbours at least `SLOT_GAP` apart (Table 1's
     default formation packs them 2·Dr + 1 mm apart, the closest the slots may be).
  5. When the route turns by Δφ, a slot at radius R moves R·Δφ about the target, and a robot
     catches up at most at vmax − vg. With rings out to R_max the target's speed is lowered to
     vg' = vmax − (vmax − vg)·R_max/r, so that the outer ring catches up as fast, per metre of
     radius, as the first ring (radius r) does at Table 1's vg (unchanged for one ring, N ≤ 19
     with the 0.25 m gap; N = 32: vg 0.017 → 0.0143, N = 64: 0.0089 m/s).

Ith follows the costs: the undisturbed formation's I_MAX under the scaled weights, plus the
margin the given Ith keeps above it at N = 3 (`undisturbed_i_max`; per-robot weights by their
mean there); Table 1's Ith = 7.96 lies 0.25 below the N-gon's 8.21 at N = 3.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import model
from .params import Params

#: The tasks `EnvConfig(task=...)` takes.
TASKS = ("paper", "large_team")
#: The team size Table 1's weights were set for.
PAPER_TEAM = 3
#: The smallest N the large-team rules apply to: the first N-gon whose neighbours are as near
#: as the target (2·sin(π/6) = 1).
SCALED_FROM = 6
#: K4's factor in the large-team task (rule 2; K1/r² is added on top).
K4_FACTOR = 2.0
#: kp's factor in the large-team task (rule 3).
KP_FACTOR = 3.0
#: The neighbours' minimal centre distance on a large team's rings [m] (rule 4).
SLOT_GAP = 0.25


def scaled(task: str, n_robots: int) -> bool:
    """Whether `task`'s rules change anything at N = `n_robots`."""
    return task == "large_team" and n_robots >= SCALED_FROM


def task_formation(task: str, n_robots: int, min_gap: float) -> np.ndarray:
    """The default slot offsets of `task` at N, (N, 2) [m]; `min_gap` is the closest the slots
    may be (2·Dr + 1 mm)."""
    return model.default_formation(n_robots, max(SLOT_GAP, min_gap) if scaled(task, n_robots) else min_gap)


def task_params(task: str, n_robots: int, params: Params, formation_offsets: np.ndarray) -> Params:
    """`params` with `task`'s rules applied at N (the module docstring); unchanged for "paper"
    and below `SCALED_FROM`. Per-robot weights are scaled robot by robot."""
    if not scaled(task, n_robots):
        return params
    n = n_robots
    reach = np.linalg.norm(formation_offsets, axis=1)
    radius, outer = float(np.min(reach)), float(np.max(reach))  # the first ring's radius, the outer ring's
    k1 = np.asarray(params.K1, dtype=float)
    rules = {
        "K2": _times(params.K2, (1 - 1 / PAPER_TEAM) / (1 - 1 / n)),
        "K3": _times(params.K3, n / PAPER_TEAM),
        "K4": _weight(K4_FACTOR * np.asarray(params.K4, dtype=float) + k1 / radius**2),
        "kp": params.kp * KP_FACTOR,
        "vg": params.vmax - (params.vmax - params.vg) * outer / radius if outer > radius else params.vg,
    }
    out = dataclasses.replace(params, **rules)
    at_three = dataclasses.replace(params, **{k: float(np.mean(getattr(params, k))) for k in ("K1", "K2", "K3", "K4")})
    margin = params.Ith - undisturbed_i_max(at_three, model.polygon_formation(PAPER_TEAM))
    return dataclasses.replace(out, Ith=undisturbed_i_max(out, formation_offsets) + margin)


def undisturbed_i_max(params: Params, formation_offsets: np.ndarray) -> float:
    """I_MAX of the undisturbed formation: every robot on its slot, the target moving straight
    at vg, no obstacle (the level Table 1's Ith = 7.96 sits just above at N = 3)."""
    f = np.asarray(formation_offsets, dtype=float)
    n = len(f)
    step = np.array([params.vg * params.dt, 0.0])
    state = model.GameState(
        positions=f, prev_positions=f - step, headings=np.zeros(n), prev_v=np.full(n, params.vg),
        prev_omega=np.zeros(n), target=np.zeros(2), prev_target=-step, target_heading=0.0,
        obstacles=np.zeros((0, 2)), params=params, formation_offsets=f, iref3=params.iref3(n))
    return float(np.max(model.realised_costs(state)))


def _times(weight: float | tuple[float, ...], factor: float) -> float | tuple[float, ...]:
    return _weight(np.asarray(weight, dtype=float) * factor)


def _weight(value: np.ndarray) -> float | tuple[float, ...]:
    return float(value) if value.ndim == 0 else tuple(float(v) for v in value)

