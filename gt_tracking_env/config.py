"""`EnvConfig`: the one record of an environment's configuration, checked once.

The env is built from it (`parallel_env(**config)` makes one), and the harness uses the same
record for evaluation episodes and training runs, so every key — `params` and `formation`
included — reaches them all. `to_dict` / `from_dict` give its JSON form.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from . import model
from .params import Params
from .physics import check_substep_travel
from .scenarios import ARENA_MARGIN, SCENARIOS, scenario_family
from .tasks import TASKS, task_formation, task_params
from .validation import check_choice, check_int, check_real, is_real

#: Largest team the env accepts (the equilibrium baselines reach it by best-response search).
MAX_ROBOTS = 64
#: Largest number of obstacles an observation can hold (`obs_obstacles`).
MAX_OBS_OBSTACLES = 32
RENDER_MODES = ("human", "rgb_array")
INFO_FORMATS = ("nested", "flat")
CAMERAS = ("auto", "arena", "follow")
#: What an observation holds of the other robots: their positions ("local"), or also their
#: headings and previous commands ("team").
OBSERVATIONS = ("local", "team")
#: The env's metadata (PettingZoo's keys); the batched engine adds its own to it.
ENV_METADATA = {"render_modes": list(RENDER_MODES), "name": "target_tracking_v0", "is_parallelizable": True,
                "render_fps": 30}
#: Smallest gap between formation slots, and between a slot and the target, beyond 2·Dr [m].
SLOT_CLEARANCE = 1e-3


def agent_names(n_robots: int) -> list[str]:
    """The agents' names, `robot_0 … robot_{N-1}` (the single env's and the batched engine's)."""
    return [f"robot_{i}" for i in range(n_robots)]


def _as_params(value: Any) -> Params:
    if value is None:
        return Params()
    if isinstance(value, Params):
        return value
    if isinstance(value, Mapping):
        unknown = set(value) - set(Params.__dataclass_fields__)
        if unknown:
            raise ValueError(
                f"params has unknown fields {sorted(unknown)}; expected some of {list(Params.__dataclass_fields__)}"
            )
        return Params(**value)
    raise ValueError(f"params must be a Params, a dict of its fields or None, got {value!r}")


def _as_formation(value: Any, n_robots: int) -> float | tuple[tuple[float, float], ...] | None:
    """None, a radius, or the offsets as a tuple of (x, y) pairs (hashable, JSON-friendly)."""
    if value is None:
        return None
    if is_real(value):
        return check_real("formation radius", value, gt=0, unit="m")
    if np.iscomplexobj(value):
        raise ValueError(f"formation offsets must be real numbers, got {value!r}")
    try:
        offsets = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"formation must be None, a radius or an (N, 2) array of offsets, got {value!r}"
        ) from None
    if offsets.shape != (n_robots, 2) or not np.all(np.isfinite(offsets)):
        raise ValueError(
            f"formation offsets must be a finite array of shape ({n_robots}, 2), got shape {offsets.shape}"
        )
    return tuple((float(x), float(y)) for x, y in offsets)


@dataclass(frozen=True)
class EnvConfig:
    """Every configuration key of the env, validated on construction (a `ValueError` names
    the bad value and what was expected).

    Attributes:
        scenario: a registered scenario family (`gt_tracking_env.scenarios.SCENARIOS`):
            "paper" (the reconstruction of docs/model.md) or "random" (a new seeded route at every reset).
        n_robots: N, 1 to `MAX_ROBOTS`.
        n_obstacles: obstacles per scenario; None means the family's default (the paper
            scenario's is fixed at 2). Stored resolved.
        max_cycles: steps before truncation.
        render_mode: None, "human" or "rgb_array".
        init_noise: uniform start jitter, ± metres per coordinate, in [0, 1].
        params: the Table 1 parameters (a `Params`, or a dict of its fields).
        formation: None (`model.default_formation`: the N-gon of radius 0.78 m, rings of
            robots for N > 27), a radius [m] (an N-gon), or N (x, y) slot
            offsets in the target's frame [m]; slots must keep the robots 2·Dr + 1 mm apart and
            from the target.
        substeps: physics substeps per control period (>= 2 when T0 > 0).
        obs_obstacles: K, the nearest obstacles in each observation, 0 to `MAX_OBS_OBSTACLES`.
        observe_robots: None (every other robot in each observation, in index order: the
            shipped models' layout) or k, the k nearest other robots with a mask (0 to
            `MAX_ROBOTS`; the observation's size then does not depend on N).
        observation: "local" (default: each observed robot's position and distance) or "team"
            (adds each observed robot's heading and previous command, egocentric: what the
            controllers read, Eqs. 5-8 and the leader rule).
        info_format: "nested" (`cost_terms` and `collisions` as dicts) or "flat" (numbers only:
            `I1`..`I4`, `collisions_robot`, ...), which TorchRL and BenchMARL can carry.
        camera: the rendered view: "auto" (the whole arena when it is small, else follow the
            team), "arena" or "follow".
        task: "paper" (Table 1 and the default formation for every N) or "large_team" (from
            N = 6, the weights, kp, Ith, the rings' spacing and, with rings, the target's speed
            follow N as `gt_tracking_env.tasks` states; docs/large_teams.md). `params` then holds the
            rules' result and `given_params` what was given.
    """

    scenario: str = "paper"
    n_robots: int = 3
    n_obstacles: int | None = None
    max_cycles: int = 6000
    render_mode: str | None = None
    init_noise: float = 0.0
    params: Params = field(default_factory=Params)
    formation: float | tuple[tuple[float, float], ...] | None = None
    substeps: int = 10
    obs_obstacles: int = 4
    observe_robots: int | None = None
    observation: str = "local"
    info_format: str = "nested"
    camera: str = "auto"
    task: str = "paper"

    def __post_init__(self) -> None:
        family = scenario_family(self.scenario) if isinstance(self.scenario, str) else None
        if family is None:
            raise ValueError(f"scenario must be a scenario name (str), got {self.scenario!r}")
        n = check_int("n_robots", self.n_robots, 1, MAX_ROBOTS)
        lo, hi = family.obstacle_range
        n_obstacles = family.default_obstacles if self.n_obstacles is None else self.n_obstacles
        if lo == hi and n_obstacles != lo:
            raise ValueError(f"n_obstacles is fixed at {lo} for the {family.name} scenario, got {n_obstacles!r}")
        n_obstacles = check_int("n_obstacles", n_obstacles, lo, hi)
        if self.render_mode is not None:
            check_choice("render_mode", self.render_mode, (None, *RENDER_MODES))
        check_choice("info_format", self.info_format, INFO_FORMATS)
        check_choice("camera", self.camera, CAMERAS)
        check_choice("observation", self.observation, OBSERVATIONS)
        check_choice("task", self.task, TASKS)
        given = _as_params(self.params)
        given.check_robots(n)
        object.__setattr__(self, "given_params", given)  # what kwargs() and to_dict() hand back
        values = {
            "n_robots": n,
            "n_obstacles": n_obstacles,
            "max_cycles": check_int("max_cycles", self.max_cycles, 1),
            "init_noise": check_init_noise(self.init_noise),
            "formation": _as_formation(self.formation, n),
            "substeps": check_int("substeps", self.substeps, 2 if given.T0 > 0 else 1),
            "obs_obstacles": check_int("obs_obstacles", self.obs_obstacles, 0, MAX_OBS_OBSTACLES),
            "observe_robots": None if self.observe_robots is None else check_int("observe_robots", self.observe_robots,
                                                                                  0, MAX_ROBOTS),
        }
        for name, value in values.items():
            object.__setattr__(self, name, value)
        object.__setattr__(self, "params", given)  # the slots below need Dr only, which no task changes
        params = task_params(self.task, n, given, self.formation_offsets)
        object.__setattr__(self, "params", params)
        self._check_slots()
        check_substep_travel(params, self.substeps)

    @cached_property
    def formation_offsets(self) -> np.ndarray:
        """The slot offsets f_i in the target's frame, shape (N, 2) [m], read-only."""
        if self.formation is None:
            offsets = task_formation(self.task, self.n_robots, 2 * self.params.Dr + SLOT_CLEARANCE)
        elif isinstance(self.formation, float):
            offsets = model.polygon_formation(self.n_robots, self.formation)
        else:
            offsets = np.array(self.formation, dtype=float)
        offsets.flags.writeable = False
        return offsets

    def _check_slots(self) -> None:
        """Slots must leave the robots clear of each other and of the target, and lie within
        `ARENA_MARGIN` − Dr of it, so that every starting slot is inside the arena's walls
        (which stand `ARENA_MARGIN` beyond the route) and the observation bounds stay small."""
        f = self.formation_offsets
        reach = float(np.max(np.linalg.norm(f, axis=1)))
        limit = ARENA_MARGIN - self.params.Dr - 0.01
        if reach > limit + 1e-9:
            raise ValueError(
                f"formation reaches {reach:.3g} m from the target; expected at most ARENA_MARGIN - Dr - 0.01 = "
                f"{limit:.3g} m, so that the robots start inside the arena"
            )
        gap = 2 * self.params.Dr + SLOT_CLEARANCE
        pair = np.linalg.norm(f[:, None] - f[None], axis=-1) + np.eye(len(f)) * 1e9
        if pair.min() < gap or np.linalg.norm(f, axis=1).min() < gap:
            raise ValueError(
                f"formation offsets {np.round(f, 3).tolist()} put robots in contact with each other "
                f"or the target; expected slots at least 2*Dr = {2 * self.params.Dr} m apart and from the target"
            )

    def replace(self, **changes: Any) -> EnvConfig:
        """A copy with some keys changed (checked again; `params` as given, before the task's rules)."""
        return EnvConfig(**{**self.kwargs(), **changes})

    def kwargs(self) -> dict[str, Any]:
        """The keyword arguments of `parallel_env` that rebuild this config (`params` as given)."""
        return {f.name: self.given_params if f.name == "params" else getattr(self, f.name)
                for f in dataclasses.fields(self)}

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly dict (params as a dict of their fields); `from_dict` inverts it."""
        out = self.kwargs()
        out["params"] = dataclasses.asdict(self.given_params)
        if isinstance(self.formation, tuple):
            out["formation"] = [list(xy) for xy in self.formation]
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EnvConfig:
        """An `EnvConfig` from `to_dict`'s form (unknown keys are an error, naming them)."""
        names = {f.name for f in dataclasses.fields(cls)}
        data = _current_keys(data)
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"env config has unknown keys {sorted(unknown)}; expected some of {sorted(names)}")
        return cls(**data)


def _current_keys(data: Mapping[str, Any]) -> dict[str, Any]:
    """A stored config with the observation keys of before 2026-12-18 (`obs_robots`, and
    `obs_robot_state` True/False) in today's names, so older result sets and run folders load."""
    out = dict(data)
    if "obs_robots" in out and "observe_robots" not in out:
        out["observe_robots"] = out.pop("obs_robots")
    if "obs_robot_state" in out and "observation" not in out:
        state = out.pop("obs_robot_state")
        if not isinstance(state, bool):
            raise ValueError(f"env config's obs_robot_state must be true or false, got {state!r}")
        out["observation"] = "team" if state else "local"
    return out


def check_init_noise(value: Any) -> float:
    """The start jitter [m], finite, in [0, 1]."""
    return check_real("init_noise", value, ge=0, le=1, unit="m")


def coordinate_bound(formation_offsets: np.ndarray, params: Params) -> float:
    """Largest |coordinate| [m] anything the env reports can have, for finite space bounds.

    One bound for every registered scenario family (so a policy trained on "random" runs on
    "paper"): the largest family extent, plus the formation's reach, one period of target
    motion and half a metre of margin. A family with a larger extent widens every space.
    """
    reach = float(np.max(np.linalg.norm(formation_offsets, axis=1))) + 2 * params.vg * params.dt + 0.5
    return float(math.ceil(max(family.extent() for family in SCENARIOS.values()) + reach))
