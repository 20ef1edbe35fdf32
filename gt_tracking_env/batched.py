"""`BatchedEnv`: B independent worlds of one config, stepped together in one compiled call.

    env = gt_tracking_env.batched_env(n_worlds=1024, scenario="random")
    obs, infos = env.reset(seed=0)                      # obs (B, N, D) float32
    obs, rewards, terminations, truncations, infos = env.step(actions)   # actions (B, N) int

**Design.** Each world keeps its own pymunk space, built by the same code as
`physics.World`, so contacts between robots, target, obstacles and walls are resolved and
counted by pymunk. What `World.step` and the model do per step in Python — Eq. 9's speeds,
the unicycle chord velocities, the target's route, the substeps, the realised costs and the
observations — `_batch_kernels.step_worlds` does for all worlds in one numba call, calling
chipmunk's C functions by address (`_chipmunk.call_space_step`), with the same floating-point
operations in the same order. A period in which no contact is possible skips pymunk: the
kernel moves the bodies as chipmunk would (the same bits) instead of running the world's ten
space steps. A world builds its space in the first period that needs pymunk (the kernel skips
it and `_step_kernel` builds the space, then steps it), not at its start: a space costs ~190 KiB
at N = 3 and ~2 ms of Python to build, and a world that stays in free space (every world of the
paper scenario) never needs one — 6-8 KiB a world then instead of ~196. The single env
(`parallel_env`) is this engine with one world, so the seeding rule holds bit for bit:
`reset(seed=s)` gives world k what
`parallel_env(**config).reset(seed=s + k)` gives, and the same actions give the same
trajectory. Against the readable physics (`World` stepping pymunk at every substep) the
engine is bit-identical in free space; after contacts chipmunk's internal order (its broad
phase and contact cache have seen fewer steps) can differ by ~1e-15 m (tests hold 1e-9 m).
Alternatives: one shared space holding every world, 40 m apart, costs ~6 ms per 10 substeps
for 1,024 worlds (measured on this machine before this engine existed), about what separate
spaces cost when every world is in contact range; we did not build it, because its broad
phase would order contact pairs across worlds, which a single env never does (a copied pymunk
space already moves robots in contact by ~1e-6 m). Separate spaces stepped from Python spend
~1 µs per call more: 2.7× slower at B = 1,024 (measured with a 3-robot prototype).

**Episodes.** A world whose target reaches its route's end (termination) or that reaches
`max_cycles` (truncation) resets itself within the same `step` (auto-reset, as SB3's and
Gymnasium's same-step vector envs do): the returned observation is the new episode's first,
and `infos["final_obs"]` (B, N, D) holds the last observation of the episode that ended, with
`infos["_final_obs"]` (B,) saying which worlds ended (when none did, `final_obs` is one shared
read-only array of zeros). A world's next episodes continue its own
random generator, as `reset()` without a seed does in the single env.

**Infos** (a dict of arrays): `cost` (B, N) (= −reward), `I1` … `I4` (B, N), contacts begun
in the step by kind `collisions_robot`, `collisions_target`, `collisions_obstacle`,
`collisions_wall` (B, N), `distance_to_target` (B, N), `episode_step` (B,) and the final
observations above. Every array a `step` or `reset` returns is new, the caller's to keep: later
steps do not change it, and writing into it changes nothing in the engine (the parallel step
writes them itself, world by world, `_batch_kernels.publish_worlds`).
"""

from __future__ import annotations

import io
import json
import math
import time
import zipfile
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from . import _batch_kernels, _chipmunk, first_use, model
from .config import ENV_METADATA, EnvConfig, agent_names, coordinate_bound
from .model import N_ACTIONS, GameState
from .observations import OMEGA_MAX, ObservationLayout, StateLayout, build_state
from .physics import CONTACT_KINDS, WALL_RADIUS, World, substep_phases, substep_schedule
from .scenarios import initial_poses, scenario_family
from .compile_notice import is_cached, notice_compiling
from .threads import check_threads, using_threads
from .validation import check_int, first_line

try:  # Gymnasium >= 1.1 names the modes; on 1.0 the same value as a string
    from gymnasium.vector import AutoresetMode

    #: Gymnasium's name for how the batch auto-resets: in the step that ends an episode.
    AUTORESET_MODE: Any = AutoresetMode.SAME_STEP
except ImportError:  # pragma: no cover - gymnasium 1.0
    AUTORESET_MODE = "SameStep"

#: Largest batch accepted (memory: about 6-8 KiB per world at N = 3, plus its pymunk space for
#: a world that has come into contact range).
MAX_WORLDS = 65_536
#: The cost terms' names in infos (Eqs. 15-18).
COST_TERM_NAMES = ("I1", "I2", "I3", "I4")
#: The infos' keys of the contacts begun, one per kind.
_COLLISION_KEYS = tuple(f"collisions_{kind}" for kind in CONTACT_KINDS)
#: Fewest worlds per thread worth a parallel step (below, the step runs on the calling thread:
#: handing out a range costs more than a few worlds' periods). Measured 2026-12-22 on a quiet
#: machine, two threads against one, paper scenario: 0.86-1.05x at B = 64, 1.20-1.23x at 128.
MIN_WORLDS_PER_THREAD = 64
_FUNCTIONS = tuple(_chipmunk.function_address(f) for f in ("cpSpaceStep", "cpBodySetVelocity", "cpBodySetPosition"))


def world_memory_kib(n_robots: int, n_obstacles: int) -> float:
    """About what one world takes [KiB] once it holds its pymunk space, the space most of it:
    measured 190 at N = 3 with 2 obstacles, 466 with 32, 1,463 at N = 64 (the reliability probe
    and `scripts/benchmark.py`'s batched_scaling); the estimate stays at or above those. A world
    builds its space only when it first comes into contact range (`BatchedEnv.has_space`), so
    this is the most B worlds can take, not what they take in free space (6-8 KiB at N = 3)."""
    return 160.0 + 20.0 * n_robots + 10.0 * n_obstacles


def available_memory_bytes() -> int | None:
    """MemAvailable of /proc/meminfo, or None where it cannot be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def check_memory(n_worlds: int, n_robots: int, n_obstacles: int) -> None:
    """ValueError when B worlds would not fit the memory available now (instead of the machine
    swapping or the process being killed half-way through building them)."""
    need = n_worlds * world_memory_kib(n_robots, n_obstacles) * 1024
    free = available_memory_bytes()
    if free is not None and need > free:
        raise ValueError(f"n_worlds={n_worlds} needs about {need / 2**30:.1f} GiB ({world_memory_kib(n_robots, n_obstacles):.0f} "
                         f"KiB a world at N={n_robots} with {n_obstacles} obstacles); {free / 2**30:.1f} GiB is available: "
                         f"use fewer worlds")


def compiled_entry(kernel: Any, *args: Any) -> Any:
    """`kernel`'s compiled entry point for the numba types of `args` (compiled, or loaded from
    the cache, if need be). Calling it skips numba's dispatcher, which types a tuple argument in
    Python at every call: 49 µs a step for the engine's groups against 15 µs for the arrays they
    replaced (measured), as much as stepping 64 worlds. Later calls must pass the same types
    (`BatchedEnv` keeps one entry per kernel: its groups' types are fixed by its config)."""
    import numba

    if not hasattr(kernel, "compile"):  # NUMBA_DISABLE_JIT: the plain Python function
        return kernel
    return kernel.compile(tuple(numba.typeof(a) for a in args))


def physics_constants(p: Any) -> _batch_kernels.Physics:
    """The control period's constants of `Params` p, as the engine's kernels read them."""
    return _batch_kernels.Physics(vg=p.vg, vmax=p.vmax, dr=p.Dr, kf=p.kf, gain=p.kp * p.vmax / (p.km * p.Dr), t0=p.T0,
                                  dt=p.dt, omega_max=OMEGA_MAX, r_obstacle=p.obstacle_radius, r_wall=WALL_RADIUS)


#: The arrays holding one world's dynamic state (a row per world): what a snapshot copies. The
#: route, obstacles and walls belong to the scenario, which a snapshot holds by reference.
#: Then the reports derived from it (Eq. 9's speeds, ĝ, observations, costs).
_WORLD_STATE = ("_pos", "_prev_pos", "_head", "_prev_v", "_prev_w", "_tgt", "_prev_tgt", "_target_s", "_leg",
                "_steps", "_finished", "_clear_before", "_free",
                "_speed", "_g_hat", "_obs", "_terms", "_costs", "_distance")


class WorldSnapshot(NamedTuple):
    """One world's state at one step (`BatchedEnv.snapshot`), for `BatchedEnv.restore`."""

    config: EnvConfig  #: the config of the engine it was taken from (its `WORLD_KEYS` must match)
    scenario: Any  #: the world's scenario (route, obstacles, arena), shared, not copied
    row: np.ndarray  #: the world's state arrays and bodies' bias velocities (`_batch_kernels.pack_world`)
    rng: dict | None  #: the world's random generator's state (None in a single env's engine)
    contacts: tuple  #: chipmunk's cached contacts (`_chipmunk.contact_cache`), () when none
    time_step: float  #: the pymunk space's last step length (it scales the cached impulses)


#: The config keys that shape a world's state, which a snapshot's engine and the engine it is
#: restored into must share (`max_cycles`, `init_noise`, `info_format`... shape episodes and
#: reports only, and may differ).
WORLD_KEYS = ("scenario", "n_robots", "n_obstacles", "params", "formation", "substeps", "obs_obstacles",
              "observe_robots", "observation")


#: The format tag of `snapshots_to_bytes`.
SNAPSHOTS_FORMAT = "gt-tracking-snapshots/1"
#: chipmunk's arbiter states (cpArbiterState) and contacts per arbiter, for checking a file's.
_ARBITER_STATES = range(5)
_MAX_CONTACTS = 2


def snapshots_to_bytes(snapshots: Sequence[WorldSnapshot]) -> bytes:
    """Snapshots of one engine's worlds as one .npz (arrays and JSON text, no pickles): a
    file form of `BatchedEnv.snapshot`, read back by `snapshots_from_bytes` (exactly: floats
    travel as float64 arrays or as JSON's round-trip decimal)."""
    if not snapshots or not all(isinstance(x, WorldSnapshot) for x in snapshots):
        raise TypeError("snapshots must be a non-empty sequence of WorldSnapshot (BatchedEnv.snapshot)")
    config = snapshots[0].config
    arrays: dict[str, np.ndarray] = {}
    worlds = []
    for k, snap in enumerate(snapshots):
        if _config_difference(snap.config, config):
            raise ValueError(f"snapshot {k} is of another world than snapshot 0 ({_config_difference(snap.config, config)})")
        arrays[f"row_{k}"], arrays[f"waypoints_{k}"] = snap.row, snap.scenario.waypoints
        arrays[f"obstacles_{k}"] = snap.scenario.obstacles
        worlds.append({"scenario": snap.scenario.name, "arena": list(snap.scenario.arena), "rng": snap.rng,
                       "contacts": snap.contacts, "time_step": snap.time_step})
    arrays["meta"] = np.array(json.dumps({"format": SNAPSHOTS_FORMAT, "config": config.to_dict(), "worlds": worlds}))
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def snapshots_from_bytes(data: bytes) -> list[WorldSnapshot]:
    """`snapshots_to_bytes`'s snapshots back, each part checked (types, shapes, finite values,
    contact records chipmunk can hold); ValueError (one line) for anything else. Restore them
    with `BatchedEnv.restore` into an engine of the same world config."""
    from .scenarios.base import Scenario

    try:
        with np.load(io.BytesIO(bytes(data)), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        meta = json.loads(str(arrays.pop("meta")))
        if not isinstance(meta, dict) or meta.get("format") != SNAPSHOTS_FORMAT:
            raise ValueError(f"its format is not {SNAPSHOTS_FORMAT!r}")
        config = EnvConfig.from_dict(meta["config"])
        n, out = config.n_robots, []
        for k, world in enumerate(meta["worlds"]):
            row, waypoints, obstacles = arrays[f"row_{k}"], arrays[f"waypoints_{k}"], arrays[f"obstacles_{k}"]
            for name, a, dims in (("row", row, 1), ("waypoints", waypoints, 2), ("obstacles", obstacles, 2)):
                if a.dtype != np.float64 or a.ndim != dims or (dims == 2 and a.shape[1] != 2):
                    raise ValueError(f"world {k}'s {name} is {a.dtype} {a.shape}")
            if not (np.isfinite(waypoints).all() and np.isfinite(obstacles).all()):
                raise ValueError(f"world {k}'s scenario holds non-finite values")
            contacts = _contact_records(world["contacts"], n + 1 + len(obstacles) + 4, k)  # robots, target, obstacles, walls
            time_step = world["time_step"]
            if not isinstance(time_step, (int, float)) or not math.isfinite(time_step) or time_step < 0:
                raise ValueError(f"world {k}'s time step is {time_step!r}")
            scenario = Scenario(str(world["scenario"]), waypoints, obstacles, tuple(world["arena"]))
            out.append(WorldSnapshot(config, scenario, row, world["rng"], contacts, float(time_step)))
        return out
    except (ValueError, KeyError, TypeError, IndexError, EOFError, OSError, zipfile.BadZipFile) as err:
        message = first_line(err)
        raise ValueError(f"not snapshots we can restore: {message}") from None


def _contact_records(records: Any, n_shapes: int, k: int) -> tuple:
    """A file's contact records (JSON lists) as `_chipmunk.add_contact_cache` takes them, each
    value checked: shape places in range, chipmunk's arbiter states, at most two contacts."""
    def fail(what: str) -> ValueError:
        return ValueError(f"world {k}'s cached contacts: {what}")

    def number(x: Any) -> float:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise fail(f"{x!r} is not a finite number")
        return float(x)

    def whole(x: Any) -> int:
        if isinstance(x, bool) or not isinstance(x, int) or x < 0:
            raise fail(f"{x!r} is not a contact's hash")
        return x

    def pair(x: Any) -> tuple[float, float]:
        if not isinstance(x, list) or len(x) != 2:
            raise fail(f"{x!r} is not a vector")
        return number(x[0]), number(x[1])

    out = []
    for record in records if isinstance(records, list) else [None]:
        if not isinstance(record, list) or len(record) != 11:
            raise fail("a record of another form")
        a, b, e, u, surface_vr, normal, contacts, swapped, ticks, state, process = record
        for place in (a, b):
            if not isinstance(place, int) or isinstance(place, bool) or not 0 <= place < n_shapes:
                raise fail(f"shape {place!r} is not one of the world's {n_shapes}")
        if not isinstance(contacts, list) or len(contacts) > _MAX_CONTACTS:
            raise fail("more contacts than an arbiter holds")
        points = []
        for c in contacts:
            if not isinstance(c, list) or len(c) != 2 + len(_chipmunk.CONTACT_FIELDS):
                raise fail("a contact of another form")
            values = [whole(x) if f == "hash" else number(x) for f, x in zip(_chipmunk.CONTACT_FIELDS, c[2:])]
            points.append((pair(c[0]), pair(c[1]), *values))
        if state not in _ARBITER_STATES or not isinstance(ticks, int) or not 0 <= ticks < _chipmunk.TIMESTAMP_MODULUS:
            raise fail(f"state {state!r}, age {ticks!r}")
        out.append((a, b, number(e), number(u), pair(surface_vr), pair(normal), tuple(points), bool(swapped), ticks,
                    state, bool(process)))
    return tuple(out)


def _config_difference(a: EnvConfig, b: EnvConfig) -> str:
    """The world keys on which two configs differ, described; "" when none."""
    keys = [k for k in WORLD_KEYS if not _same(getattr(a, k), getattr(b, k))]
    return ", ".join(f"{k}={getattr(a, k)!r} against {getattr(b, k)!r}" for k in keys)


def _same(x: Any, y: Any) -> bool:
    try:
        return bool(x == y)
    except ValueError:
        return False


class GameArrays(NamedTuple):
    """Every world's game state at t_n as read-only arrays (B leading): what `game_state(w)`
    holds, plus what the engine has already derived from it — for compiled controllers that
    decide all worlds at once (`baselines.batch`) without building a `GameState` per world."""

    positions: np.ndarray  #: p_i(t_n), (B, N, 2) [m]
    prev_positions: np.ndarray  #: p_i(t_{n-1}), (B, N, 2) [m]
    headings: np.ndarray  #: θ_i(t_n), (B, N) [rad]
    prev_v: np.ndarray  #: v_i(t_{n-1}), (B, N) [m/s]
    prev_omega: np.ndarray  #: ω_i(t_{n-1}), (B, N) [rad/s]
    speed: np.ndarray  #: v_i(t_n), Eq. 9, (B, N) [m/s]
    target: np.ndarray  #: g(t_n), (B, 2) [m]
    prev_target: np.ndarray  #: g(t_{n-1}), (B, 2) [m]
    predicted_target: np.ndarray  #: ĝ, Eq. 6, (B, 2) [m]
    route_heading: np.ndarray  #: direction of the target's current route leg, (B,) [rad]
    obstacles: np.ndarray  #: o_k, (B, M, 2) [m]
    realised_costs: np.ndarray  #: I_i on the real state (= −reward), (B, N)


class ReadOnlyView:
    """A `BatchedEnv` attribute that is a read-only view of one of its state arrays (built once:
    the arrays are never reallocated), documented by its `doc`."""

    def __init__(self, array: str, doc: str) -> None:
        self.array, self.__doc__, self.name = array, f"{doc} A read-only view.", array

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, engine: Any, owner: type | None = None) -> Any:
        return self if engine is None else engine._views[self.array]

    def __set__(self, engine: Any, value: Any) -> None:
        raise AttributeError(f"{self.name} is a read-only view of the engine's state; it cannot be set")


class BatchedEnv:
    """B worlds of one `EnvConfig` (see the module docstring).

    Args:
        n_worlds: B, 1 to `MAX_WORLDS`.
        n_threads: threads stepping the worlds (default: numba's count, i.e. every core unless
            the process set fewer, as the evaluation's worker processes do);
            the results do not depend on it. Batches under `MIN_WORLDS_PER_THREAD` (64)
            worlds per thread run on the calling thread.
        **config: the keys of `EnvConfig` (as `parallel_env` takes them); `render_mode` must
            be None (render one world with `parallel_env` instead).

    Attributes (Gymnasium's vector names where they fit a batch of multi-agent worlds):
        num_envs: B (= `n_worlds`).
        single_observation_space, single_action_space: one robot's (the single env's
            `observation_space(agent)`, `action_space(agent)`).
        observation_space, action_space: the batch's, Box (B, N, D) and MultiDiscrete (B, N) of
            3 — what `reset`/`step` return and `step` takes (built on first use).
        state_space (= single_state_space): one world's `state()` vector, as the single env's.
        metadata: the single env's, with `autoreset_mode` (a world that ends restarts within
            the same `step`; its last observation is in `infos["final_obs"]`: Gymnasium's
            same-step mode).
        observation_layout, state_layout: the single env's layouts.
    """

    def __init__(self, n_worlds: int, n_threads: int | None = None, **config: Any) -> None:
        self.n_worlds = check_int("n_worlds", n_worlds, 1, MAX_WORLDS)
        self.render_mode = None
        self.config = EnvConfig(**config)
        if self.config.render_mode is not None:
            raise ValueError(f"render_mode must be None for a batched env, got {self.config.render_mode!r}; "
                             f"render one world with parallel_env(render_mode=...) instead")
        c = self.config
        check_memory(self.n_worlds, c.n_robots, c.n_obstacles)
        self.n_robots, self.params = c.n_robots, c.params
        self.possible_agents = agent_names(c.n_robots)
        self.family = scenario_family(c.scenario)
        self.observation_layout = ObservationLayout(c.n_robots, c.obs_obstacles, c.observe_robots, c.observation == "team")
        self._obs_fields = self.observation_layout.fields()
        self.state_layout = StateLayout(c.n_robots, c.n_obstacles)
        bound = coordinate_bound(c.formation_offsets, c.params)
        self.single_observation_space = self.observation_layout.space(2.0 * bound)
        self.single_action_space = spaces.Discrete(N_ACTIONS)
        self.state_space = self.single_state_space = self.state_layout.space(bound)
        self._batched_spaces: tuple[spaces.Box, spaces.MultiDiscrete] | None = None
        self.n_threads = check_threads(n_threads)
        self._first_use()
        p = self.params
        self._physics = physics_constants(p)
        self._offsets = np.ascontiguousarray(c.formation_offsets, dtype=float)
        self._iref3 = p.iref3(c.n_robots)
        self._weights = np.ascontiguousarray(p.weights(c.n_robots))
        self._gaps = model.i1_gaps(p)
        #: The model's per-robot constants, read-only: f_i (N, 2), Iref3_i (N,), K1..K4 (N, 4)
        #: and Eq. 15's gaps (3,), as `GameState` and `model.predicted_game` hold them.
        self.formation_offsets, self.iref3, self.weights, self.i1_gaps = (
            _frozen_copy(a) for a in (self._offsets, self._iref3, self._weights, self._gaps))
        self._substeps = _batch_kernels.Substeps(np.array([count for _, count in substep_phases(p, c.substeps)], dtype=np.int64),
                                    *substep_schedule(p, c.substeps))
        self._team = _batch_kernels.Team(model.OMEGAS, self._offsets, self._iref3, self._weights, self._gaps, self._obs_fields)
        self._entries: dict[Any, Any] = {}  # compiled entry points (`_entry`)
        self._allocate()
        self._worlds: list[World | None] = [None] * self.n_worlds
        self._scenarios: list[Any] = [None] * self.n_worlds
        self._states: list[GameState] | None = None
        self._arrays: GameArrays | None = None  # `game_arrays()`, built once per state
        #: The terminal `GameState` of each world that ended in the last `step` (before its reset).
        self.final_game_states: dict[int, GameState] = {}
        self._rngs: list[np.random.Generator] = []
        self._closed = False

    def _first_use(self) -> None:
        """On a first use (kernels not cached) the kernels run as Python while a helper process
        compiles them (`first_use`), or, for a large batch, compile here after a notice."""
        def kernels() -> list[Any]:
            names = ["step_worlds", "observe_worlds", "publish_worlds", "end_step"]
            if self.n_threads > 1 and self.n_worlds >= 2 * MIN_WORLDS_PER_THREAD:
                names.append("step_worlds_parallel")
            return [getattr(_batch_kernels, name) for name in names]  # read now: `first_use` swaps them

        if (first_use.interpreted() or not all(is_cached(k) for k in kernels())) and first_use.start(self.n_worlds):
            return
        notice_compiling("the engine's kernels", *kernels(), seconds="10 s")

    def __getstate__(self) -> dict[str, Any]:
        raise TypeError("a BatchedEnv cannot be copied or pickled (its worlds are live pymunk spaces); build another "
                        "with batched_env(n_worlds, **env.config.kwargs()) and reset it with the same seed")

    # --- state ----------------------------------------------------------------------------

    def _allocate(self, n_points: int = 2) -> None:
        b, n, m = self.n_worlds, self.n_robots, self.config.n_obstacles
        f = np.float64
        self._pos, self._prev_pos = np.zeros((b, n, 2)), np.zeros((b, n, 2))
        self._head, self._prev_v, self._prev_w, self._speed = (np.zeros((b, n)) for _ in range(4))
        self._tgt, self._prev_tgt, self._g_hat = np.zeros((b, 2)), np.zeros((b, 2)), np.zeros((b, 2))
        self._target_s, self._leg = np.zeros(b), np.zeros(b, dtype=np.int64)
        self._last_tv, self._has_last_tv = np.zeros((b, 2)), np.zeros(b, dtype=np.bool_)
        self._obstacles = np.zeros((b, m, 2), dtype=f)
        self._spaces = np.zeros(b, dtype=np.uintp)
        self._robots = np.zeros((b, n), dtype=np.uintp)
        self._targets = np.zeros(b, dtype=np.uintp)
        self._needs_space = np.zeros(b, dtype=np.bool_)
        self._skip_none = np.zeros(b, dtype=np.bool_)  # `observe_worlds`' mask when one world is observed
        self._steps = np.zeros(b, dtype=np.int64)
        self._obs = np.zeros((b, n, self.observation_layout.size), dtype=np.float32)
        self._terms, self._costs, self._distance = np.zeros((b, n, 4)), np.zeros((b, n)), np.zeros((b, n))
        self._finished = np.zeros(b, dtype=np.bool_)
        self._arena = np.zeros((b, 4))
        self._clear_before, self._free = np.ones(b, dtype=np.bool_), np.zeros(b, dtype=np.bool_)
        self._contacts = np.zeros((b, n, len(CONTACT_KINDS)), dtype=np.int64)
        self._state_arrays = tuple(getattr(self, name) for name in _WORLD_STATE)
        self._work = _batch_kernels.work_arrays(n, m, self._substeps.durations.shape[0])
        self._world_arrays = _batch_kernels.WorldArrays(
            self._pos, self._prev_pos, self._head, self._prev_v, self._prev_w, self._speed, self._tgt, self._prev_tgt,
            self._g_hat, self._target_s, self._leg, self._last_tv, self._has_last_tv, self._clear_before, self._free,
            self._finished)
        self._scene = _batch_kernels.Scene(self._obstacles, self._arena)
        self._reports = _batch_kernels.Reports(self._obs, self._terms, self._costs, self._distance)
        self._no_outputs = self._new_outputs(0)  # `advance`: a parallel step that publishes nothing
        self._chipmunk = _batch_kernels.Chipmunk(*_FUNCTIONS, self._spaces, self._robots, self._targets,
                                                 self._needs_space)
        self._packed_size = sum(a[0].size for a in self._state_arrays) + 2 * n  # + the bodies' bias velocities
        # read-only views handed out (built once: the arrays are never reallocated)
        self._views = {name: _read_only(getattr(self, name)) for name in (
            "_pos", "_prev_pos", "_head", "_prev_v", "_prev_w", "_speed", "_tgt", "_prev_tgt", "_g_hat", "_obstacles",
            "_costs", "_finished", "_obs", "_terms", "_distance", "_contacts")}
        self._routes(n_points)

    def _routes(self, n_points: int) -> None:
        """Route arrays padded to `n_points` waypoints (grown when a longer route comes)."""
        b = self.n_worlds
        old = getattr(self, "_waypoints", None)
        self._waypoints = np.zeros((b, n_points, 2))
        self._cumulative = np.full((b, n_points), np.inf)
        self._units, self._leg_headings = np.zeros((b, n_points, 2)), np.zeros((b, n_points))
        self._n_points, self._length = np.zeros(b, dtype=np.int64), np.zeros(b)
        self._route_arrays = _batch_kernels.Routes(self._waypoints, self._cumulative, self._units, self._leg_headings,
                                      self._n_points, self._length)
        if old is not None:  # keep the routes already drawn
            for w, scenario in enumerate(self._scenarios):
                if scenario is not None:
                    self._put_route(w, scenario.route)

    def _put_route(self, w: int, route: Any) -> None:
        p = len(route.waypoints)
        if p > self._waypoints.shape[1]:
            self._routes(p)
        self._waypoints[w, :p], self._cumulative[w, :p] = route.waypoints, route.cumulative
        self._cumulative[w, p:] = np.inf
        self._units[w, :p - 1], self._leg_headings[w, :p - 1] = route.units, route.leg_headings
        self._n_points[w], self._length[w] = p, route.length

    def _start(self, w: int) -> None:
        """World w's next episode from its own generator."""
        self.start_world(w, self._rngs[w], self.config.init_noise)

    def start_world(self, w: int, rng: np.random.Generator, init_noise: float) -> None:
        """World w's next episode drawn from `rng` with start jitter `init_noise`: the scenario,
        the start poses and the reports of the start (what the single env's `reset` does; it
        calls this on its one-world engine). Its pymunk space is built when it first needs one."""
        first_use.refresh()
        c = self.config
        scenario = self.family.build(rng, c.n_obstacles, c.formation_offsets)
        positions, headings = initial_poses(scenario, c.formation_offsets, c.params, rng, init_noise)
        self._attach_world(w, scenario)
        self._pos[w] = self._prev_pos[w] = positions
        self._head[w], self._prev_v[w], self._prev_w[w] = headings, 0.0, 0.0
        self._tgt[w] = self._prev_tgt[w] = scenario.route.point(0.0)
        self._target_s[w], self._leg[w], self._has_last_tv[w], self._steps[w] = 0.0, 0, False, 0
        self._finished[w] = False  # a new episode's target is at its route's start
        self._clear_before[w] = True  # no space yet: no cached contact
        self._free[w] = False  # its space, once built, has the bodies where the arrays say
        self._observe(w)
        self._check_costs(self._costs[w:w + 1], w)

    def _observe(self, w: int) -> None:
        """World w's reports (Eq. 9's speeds, ĝ, realised costs, observations) of its state."""
        groups = (self._world_arrays, self._route_arrays, self._scene, self._team, self._physics, self._work,
                  self._reports)
        args = (w, w + 1, self._skip_none, _batch_kernels.ALL_REPORTS, *groups)
        self._entry(_batch_kernels.observe_worlds, *args)(*args)

    def _attach_world(self, w: int, scenario: Any) -> None:
        """`scenario` (route, obstacles, walls) into world w's arrays; its pymunk space, if it had
        one, is dropped (`_build_space` builds the new one when it is needed)."""
        self._worlds[w], self._scenarios[w] = None, scenario
        self._spaces[w] = self._targets[w] = 0
        self._robots[w] = 0
        self._states = self._arrays = None
        self._put_route(w, scenario.route)
        self._obstacles[w] = scenario.obstacles
        self._arena[w] = scenario.arena

    def _build_space(self, w: int, positions: np.ndarray, headings: np.ndarray, target: np.ndarray) -> None:
        """World w's pymunk space (`physics.World`) with the robots at `positions` and the target
        at `target`, its bodies' addresses into the arrays. Built when the world first needs
        pymunk (a period in which a contact is possible), not at the start: a space costs
        ~190 KiB at N = 3 (chipmunk allocates its contact and broad-phase buffers by the 32 KiB
        at the first step), and a world that stays in free space never needs one."""
        c = self.config
        world = World(self._scenarios[w], c.params, positions, headings, c.substeps, contacts=self._contacts[w],
                      target=target)
        self._worlds[w] = world
        self._spaces[w] = _chipmunk.address(world.space_handle)
        self._robots[w] = [_chipmunk.address(h) for h in world.robot_handles]
        self._targets[w] = _chipmunk.address(world.target_handle)

    def _build_missing_spaces(self, worlds: np.ndarray) -> None:
        """The spaces of `worlds` that have none, at their current state."""
        for w in worlds.tolist():
            if self._spaces[w] == 0 and self._scenarios[w] is not None:
                self._build_space(w, self._pos[w], self._head[w], self._tgt[w])

    # --- snapshots ------------------------------------------------------------------------

    def snapshot(self, w: int) -> WorldSnapshot:
        """World w's whole state now (`WorldSnapshot`), for `restore` into worlds of this or
        another engine of the same config: positions, headings, commands, the target's place on
        its route, the reports, the episode step and the world's random generator. Costs no
        more late in an episode than early (about 10 µs at N = 3)."""
        self._require_open("snapshot()")
        w = self._world_index(w)
        row = np.empty(self._packed_size)
        _batch_kernels.pack_world(w, self._state_arrays, self._robots, row)
        rng = self._rngs[w].bit_generator.state if self._rngs else None
        world = self._worlds[w]
        cache = _chipmunk.contact_cache(world.space, world.shapes) if self._holds_contacts(w) else ()
        time_step = 0.0 if world is None else _chipmunk.time_step(world.space)  # no space: never stepped
        return WorldSnapshot(self.config, self._scenarios[w], row, rng, cache, time_step)

    def copy_worlds(self, source: int, targets: Any) -> None:
        """World `source`'s state into each of `targets` (an index, indices or a boolean mask of
        B): `restore(snapshot(source), targets)`, e.g. to branch one world into candidate
        futures. Each target then steps as `source` would (within 1e-9 m through contacts, see
        `restore`)."""
        self.restore(self.snapshot(source), targets)

    def restore(self, snapshot: Any, worlds: Any) -> None:
        """Put `snapshot` (of `snapshot(w)` or a single env's `snapshot()`) into `worlds` (an
        index, indices or a boolean mask of B): each continues as the world it was taken from.

        Stepping after a restore gives the original's trajectory bit for bit in free space. The
        restored world's pymunk space is its own (built afresh when it held another scenario or
        a contact of its own); what chipmunk carries from one step to the next is carried: the
        cached contacts with their accumulated impulses, state and age (`_chipmunk.contact_cache`:
        a contact in progress continues, is not counted again as begun, and warm-starts the
        solver as in the original), the bodies' bias velocities (the position correction the
        solver leaves for the next step) and the space's last step length (which scales the
        warm start). Not carried: the order in which the space's broad phase lists contact pairs
        (it depends on the space's whole history); with several contacts at once the solver may
        visit them in another order, which moves robots in contact by ~1e-15 m (measured over
        500 contact-rich steps; the tests hold 1e-9 m). Taking a snapshot changes nothing in the
        world it is taken from."""
        self._require_open("restore()")
        snap = getattr(snapshot, "world", snapshot)  # a single env's snapshot carries a world's
        if not isinstance(snap, WorldSnapshot):
            raise TypeError(f"snapshot must be a WorldSnapshot (BatchedEnv.snapshot) or a single env's snapshot(), "
                            f"got {type(snapshot).__name__}")
        if snap.config is not self.config and _config_difference(snap.config, self.config):
            raise ValueError(f"the snapshot is of another world ({_config_difference(snap.config, self.config)}); "
                             f"restore it into an engine built with the same {', '.join(WORLD_KEYS)}")
        targets = self._world_indices(worlds)
        n = self.n_robots
        # a target whose space may cache a contact of its own, or holds another scenario, drops it
        for j in targets.tolist():
            if self._scenarios[j] is not snap.scenario or self._holds_contacts(j):
                self._attach_world(j, snap.scenario)
        _batch_kernels.unpack_worlds(targets, snap.row, self._state_arrays, _FUNCTIONS[2], self._robots, self._targets)
        if snap.contacts or np.any(snap.row[-2 * n:]):  # chipmunk state to carry: every target needs its space
            spaceless = targets[self._spaces[targets] == 0]
            self._build_missing_spaces(spaceless)  # at the state just restored
            _batch_kernels.unpack_worlds(spaceless, snap.row, self._state_arrays, _FUNCTIONS[2], self._robots,
                                         self._targets)  # now into their bodies too
        rows = targets.tolist()
        for j in rows if len(rows) < 8 else (rows,):  # a few worlds: plain indexing is faster
            self._has_last_tv[j] = False  # the target body's velocity is set at the next step
            self._contacts[j] = 0
        self._states = self._arrays = None
        for j in rows:
            if self._worlds[j] is None:  # no space (none was needed): built when it is
                continue
            space = self._worlds[j].space
            if snap.contacts:
                _chipmunk.add_contact_cache(space, self._worlds[j].shapes, snap.contacts)
            _chipmunk.set_time_step(space, snap.time_step)
        if snap.rng is not None and self._rngs:
            for j in rows:
                self._rngs[j].bit_generator.state = snap.rng

    def _holds_contacts(self, w: int) -> bool:
        """Whether world w's pymunk space may cache a contact (chipmunk keeps one for three
        substeps after the bodies part): never after a period in which no contact was possible
        (with at least three substeps); else asked of the bodies."""
        if self._clear_before[w] and self.config.substeps >= 3:
            return False
        world = self._worlds[w]
        return world is not None and _chipmunk.cached_contacts(world.space) > 0

    def _world_index(self, w: Any) -> int:
        if isinstance(w, bool) or not isinstance(w, (int, np.integer)) or not 0 <= w < self.n_worlds:
            raise ValueError(f"world must be an index in 0..{self.n_worlds - 1}, got {w!r}")
        return int(w)

    def _world_indices(self, worlds: Any) -> np.ndarray:
        """`worlds` as int64 indices: one index, indices, or a boolean mask of B."""
        b = self.n_worlds
        if type(worlds) is int and 0 <= worlds < b:  # the common case, checked first
            return np.full(1, worlds, dtype=np.int64)
        if isinstance(worlds, (int, np.integer)) and not isinstance(worlds, (bool, np.bool_)):
            return np.array([self._world_index(worlds)])
        w = np.asarray(worlds)
        if w.dtype == np.bool_:
            if w.shape != (b,):
                raise ValueError(f"worlds as a mask must have shape ({b},), got shape {w.shape}")
            return np.flatnonzero(w)
        if w.ndim != 1 or not np.issubdtype(w.dtype, np.integer):
            raise ValueError(f"worlds must be a world index, indices in 0..{b - 1} or a boolean mask of {b}, "
                             f"got {worlds!r}")
        if w.size and (w.min() < 0 or w.max() >= b):
            raise ValueError(f"worlds must be indices in 0..{b - 1}, got {int(w[(w < 0) | (w >= b)][0])}")
        return np.unique(w.astype(np.int64))

    # --- API ------------------------------------------------------------------------------

    @property
    def num_envs(self) -> int:
        """B, Gymnasium's name for the batch size."""
        return self.n_worlds

    @property
    def metadata(self) -> dict[str, Any]:
        return {**ENV_METADATA, "render_modes": [], "autoreset_mode": AUTORESET_MODE}

    def _vector_spaces(self) -> tuple[spaces.Box, spaces.MultiDiscrete]:
        if self._batched_spaces is None:  # (B, N, D) bounds: built when asked for, not per engine
            single, shape = self.single_observation_space, (self.n_worlds, self.n_robots)
            box = spaces.Box(np.broadcast_to(single.low, shape + single.shape).copy(),
                             np.broadcast_to(single.high, shape + single.shape).copy(), dtype=single.dtype)
            self._batched_spaces = (box, spaces.MultiDiscrete(np.full(shape, N_ACTIONS, dtype=np.int64)))
        return self._batched_spaces

    @property
    def observation_space(self) -> spaces.Box:
        """The batch's observations, Box (B, N, D)."""
        return self._vector_spaces()[0]

    @property
    def action_space(self) -> spaces.MultiDiscrete:
        """The batch's actions, MultiDiscrete (B, N) of 3 (`sample()` is a valid `step` input)."""
        return self._vector_spaces()[1]

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Every world's first observation (B, N, D) and the infos at the start; world k is
        seeded with `seed + k` (with None, each world draws fresh entropy)."""
        self._require_open("reset()")
        if seed is not None:
            seed = check_int("seed", seed, 0)
        self._rngs = [seeding.np_random(None if seed is None else seed + k)[0] for k in range(self.n_worlds)]
        self._contacts[:] = 0
        for w in range(self.n_worlds):
            self._start(w)
        out = self._published()
        return out.obs, self._infos(out, np.zeros(self.n_worlds, dtype=np.bool_))

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """One control period of every world with `actions` (B, N) integers in {0, 1, 2}."""
        self._require_open("step()")
        if not self._rngs:
            raise RuntimeError("step() called before reset(); call env.reset() first")
        turns = self._check_actions(actions)
        self._contacts[:] = 0
        self._states = self._arrays = None
        b = self.n_worlds
        out = self._new_outputs(b)
        self._step_kernel(turns, out)  # `out`: the step's reports, contacts and rewards
        terminated, truncated, episode_step = np.empty(b, dtype=np.bool_), np.empty(b, dtype=np.bool_), np.empty(b, dtype=np.int64)
        ending = (self._finished, self._steps, self.config.max_cycles, self._costs, terminated, truncated, episode_step)
        n_ended, bad = self._entry(_batch_kernels.end_step, *ending)(*ending)
        if bad >= 0:  # rare: the whole check names the world and the weights
            self._check_costs(self._costs)
        ended = (terminated | truncated) if n_ended else np.zeros(b, dtype=np.bool_)
        infos = self._infos(out, ended, episode_step, n_ended > 0)  # the ended step's, kept through the resets
        self._states = self._arrays = None
        self.final_game_states = {}
        if n_ended:
            worlds = np.flatnonzero(ended).tolist()
            self.final_game_states = {w: self.game_state(w) for w in worlds}
            for w in worlds:
                self._start(w)
                out.obs[w] = self._obs[w]  # the next episode's first observation (auto-reset)
        return out.obs, out.rewards, terminated, truncated, infos

    def reset_worlds(self, worlds: Any) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Restart the episodes of `worlds` (an index, indices or a boolean mask of B), each from
        its own generator as an auto-reset does; the other worlds are untouched (none chosen:
        nothing changes). Returns every world's observations (B, N, D) and infos (the restarted
        worlds' at their start)."""
        self._require_open("reset_worlds()")
        if not self._rngs:
            raise RuntimeError("reset_worlds() called before reset(); call env.reset() first")
        chosen = self._world_indices(worlds)
        self._contacts[chosen] = 0
        self._states = self._arrays = None
        for w in chosen.tolist():
            self._start(w)
        out = self._published()
        return out.obs, self._infos(out, np.zeros(self.n_worlds, dtype=np.bool_))

    def advance(self, turns: np.ndarray) -> np.ndarray:
        """One control period of every world with checked actions `turns` (B, N) int64 and no
        auto-reset: returns the contacts begun (B, N, 4), a view; the reports are in place.
        What the single env steps its one-world engine with."""
        self._require_open("advance()")
        self._contacts[:] = 0
        self._states = self._arrays = None
        self._step_kernel(turns, self._no_outputs)
        self._check_costs(self._costs)
        self._steps += 1
        return self._contacts

    def _step_kernel(self, turns: np.ndarray, out: _batch_kernels.Outputs) -> None:
        """One period of every world; its outputs published into `out` (empty: none)."""
        first_use.refresh()  # compiled from here on once the helper is done
        ranges = min(self.n_threads, self.n_worlds // MIN_WORLDS_PER_THREAD)
        engine = self._groups(np.ascontiguousarray(turns, dtype=np.int64))  # the types compiled for
        step = self._entry(_batch_kernels.step_worlds, 0, 0, engine, self._work)
        publishing = out.obs.shape[0] > 0
        if ranges <= 1:
            step(0, self.n_worlds, engine, self._work)
            if publishing:
                self._publish(0, self.n_worlds, out)
        else:
            with using_threads(self.n_threads):
                self._entry(_batch_kernels.step_worlds_parallel, ranges, engine, self._contacts, out)(
                    ranges, engine, self._contacts, out)
        if self._needs_space.any():  # worlds that left free space without a space: build it, step them
            waiting = np.flatnonzero(self._needs_space)
            self._needs_space[waiting] = False
            self._build_missing_spaces(waiting)
            for w in waiting.tolist():
                step(w, w + 1, engine, self._work)
                if publishing:
                    self._publish(w, w + 1, out)

    def _new_outputs(self, n_worlds: int) -> _batch_kernels.Outputs:
        """Uninitialised output arrays of `n_worlds` worlds (a step's: all of them)."""
        b, n, kinds = n_worlds, self.n_robots, len(CONTACT_KINDS)
        return _batch_kernels.Outputs(np.empty((b, n, self.observation_layout.size), dtype=np.float32), np.empty((b, n)),
                                      np.empty((b, n)), np.empty((4, b, n)), np.empty((kinds, b, n), dtype=np.int64),
                                      np.empty((b, n)))

    def _publish(self, lo: int, hi: int, out: _batch_kernels.Outputs) -> None:
        self._entry(_batch_kernels.publish_worlds, lo, hi, self._reports, self._contacts, out)(
            lo, hi, self._reports, self._contacts, out)

    def _published(self) -> _batch_kernels.Outputs:
        """Every world's current reports in new output arrays (what `reset` returns)."""
        out = self._new_outputs(self.n_worlds)
        self._publish(0, self.n_worlds, out)
        return out

    def _check_costs(self, costs: np.ndarray, first: int = 0) -> None:
        """The realised costs (of worlds `first`, ... in `costs`) are finite, or a ValueError
        names the world and the weights (an overflowing K1..K4 would otherwise travel on as inf
        or NaN rewards)."""
        if not np.isfinite(costs).all():
            w = first + int(np.flatnonzero(~np.isfinite(costs).all(axis=1))[0])
            p = self.params
            raise ValueError(f"world {w}: the realised costs {self._costs[w].tolist()} are not finite; the cost "
                             f"weights K1={p.K1}, K2={p.K2}, K3={p.K3}, K4={p.K4} overflow (expected weights "
                             f"whose weighted terms stay finite)")

    def _entry(self, kernel: Any, *args: Any) -> Any:
        """`compiled_entry` of `kernel` for this engine's calls (typed at the first)."""
        entry = self._entries.get(kernel)
        if entry is None:
            entry = self._entries[kernel] = compiled_entry(kernel, *args)
        return entry

    def kernel_arguments(self, turns: np.ndarray) -> _batch_kernels.Engine:
        """The engine's arrays in `_batch_kernels.Engine`'s named groups, with `turns` (B, N)
        int64 as the actions: what `_batch_kernels.step_worlds` steps, and what compiled code
        that steps the worlds itself, many periods in one call, takes
        (`baselines._batch_kernels.rollout_worlds`, with its own `_batch_kernels.work_arrays`);
        it then calls `kernel_steps_done`. Every world gets its pymunk space first (such code
        cannot stop to build one)."""
        self._require_open("kernel_arguments()")
        self._build_missing_spaces(np.flatnonzero(self._spaces == 0))
        return self._groups(turns)

    def _groups(self, turns: np.ndarray) -> _batch_kernels.Engine:
        return _batch_kernels.Engine(turns, self._chipmunk, self._world_arrays, self._route_arrays, self._scene, self._team,
                        self._physics, self._substeps, self._reports)

    def kernel_steps_done(self, periods: int) -> None:
        """After compiled code stepped every world `periods` times through `kernel_arguments`
        (without auto-reset): the episode steps counted, the reports checked (`contacts` holds
        the contacts begun over those periods; zero it first with `clear_contacts`)."""
        self._require_open("kernel_steps_done()")
        self._steps += periods
        self._states = self._arrays = None
        self._check_costs(self._costs)

    def clear_contacts(self) -> None:
        """Zero `contacts` (as every `step` and `advance` does first)."""
        self._contacts[:] = 0

    contacts = ReadOnlyView("_contacts", "The contacts begun in the last `step` or `advance` (B, N, 4: robot, "
                                         "target, obstacle, wall).")
    finished = ReadOnlyView("_finished", "Whether each world's target has reached its route's end (B,).")
    observations = ReadOnlyView("_obs", "The current observations (B, N, D) (`step` returns copies).")
    costs = ReadOnlyView("_costs", "Each robot's realised cost I_i (B, N).")
    terms = ReadOnlyView("_terms", "The realised cost terms I1..I4 (B, N, 4).")
    distance = ReadOnlyView("_distance", "Each robot's distance to the target (B, N).")

    @property
    def has_space(self) -> np.ndarray:
        """Which worlds hold a pymunk space now (B,) bool, read-only: a world builds its space in
        the first period in which a contact is possible and drops it when it restarts; one that
        stays in free space (the paper scenario's worlds) never builds one."""
        out = self._spaces != 0
        out.flags.writeable = False
        return out

    @property
    def free_share(self) -> float:
        """The share of worlds whose last period ran in free space (no pymunk substeps)."""
        return float(self._free.mean())

    def _time_reports(self, part: int) -> None:
        idle = np.zeros((self.n_worlds, self.n_robots), dtype=np.int64)  # not stepped: the actions are not read
        _batch_kernels.time_reports(part, self._groups(idle))

    def timings(self, actions: Any, repeats: int = 20) -> dict[str, float]:
        """Where a step's time goes [s, median of `repeats`], for the benchmark: the whole `step`,
        its compiled call, and within that the realised costs (the model) and the observations
        (Eq. 9 and the observation vectors), each recomputed for every world as a step does;
        the rest of the compiled call is the physics (commands, route, pymunk, record). Steps
        the worlds 2·`repeats` times."""
        self._require_open("timings()")
        turns = self._check_actions(actions)
        parts: dict[str, list[float]] = {"step": [], "compiled": [], "model": [], "observations": []}
        for _ in range(repeats):
            t0 = time.perf_counter()
            self.step(turns)
            t1 = time.perf_counter()
            self._step_kernel(turns, self._new_outputs(self.n_worlds))
            t2 = time.perf_counter()
            self._time_reports(0)
            t3 = time.perf_counter()
            self._time_reports(1)
            t4 = time.perf_counter()
            for key, value in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                parts[key].append(value)
        out = {key: float(np.median(values)) for key, values in parts.items()}
        out["physics"] = out["compiled"] - out["model"] - out["observations"]
        out["python"] = out["step"] - out["compiled"]
        return out

    def _check_actions(self, actions: Any) -> np.ndarray:
        expected = (self.n_worlds, self.n_robots)
        if isinstance(actions, np.ma.MaskedArray):  # np.asarray would drop the mask silently
            raise ValueError(f"actions must be a plain integer array of shape {expected}, got a masked array")
        a = np.asarray(actions)
        if a.shape != expected:
            raise ValueError(f"actions must have shape (n_worlds, n_robots) = {expected}, got shape {a.shape}")
        if a.dtype.kind not in "iu":  # not bool, float, timedelta64 (a numpy integer subtype) or objects
            raise ValueError(f"actions must be integers in {{0, 1, 2}} of shape {expected}, got dtype {a.dtype}")
        turns = np.ascontiguousarray(a, dtype=np.int64)
        # one pass: as unsigned, a negative action (or a uint64 past int64's range) exceeds 2 too
        if turns.size and turns.view(np.uint64).max() > 2:
            bad = a[(a < 0) | (a > 2)][0]
            raise ValueError(f"actions must be in {{0, 1, 2}}, got {bad} (shape {expected})")
        return turns

    def _infos(self, out: _batch_kernels.Outputs, ended: np.ndarray, episode_step: np.ndarray | None = None,
               any_ended: bool | None = None) -> dict[str, np.ndarray]:
        """The infos of `out` (published, before any reset of the `ended` worlds; `any_ended`,
        whether there are any, when the caller knows it); `episode_step` new (default: a copy
        of the steps)."""
        infos: dict[str, np.ndarray] = {"cost": out.costs}
        infos.update(zip(COST_TERM_NAMES, out.terms))
        infos.update(zip(_COLLISION_KEYS, out.contacts))
        infos["distance_to_target"] = out.distance
        infos["episode_step"] = self._steps.copy() if episode_step is None else episode_step
        if not (ended.any() if any_ended is None else any_ended):  # no world ended: one shared read-only array of zeros (no 4 kB per world to clear)
            if getattr(self, "_no_final_obs", None) is None:
                self._no_final_obs = np.zeros_like(self._obs)
                self._no_final_obs.flags.writeable = False
            final_obs = self._no_final_obs
        else:
            final_obs = np.zeros_like(self._obs)
            final_obs[ended] = out.obs[ended]
        infos["final_obs"], infos["_final_obs"] = final_obs, ended.copy()
        return infos

    def game_states(self) -> list[GameState]:
        """Each world's `GameState` at t_n (what `env.unwrapped.game_state()` gives a single env);
        built once per step and shared."""
        self._require_open("game_states()")
        if not self._rngs:
            raise RuntimeError("game_states() called before reset(); call env.reset() first")
        if self._states is None:
            self._states = [self.game_state(w) for w in range(self.n_worlds)]
        return self._states

    def game_arrays(self) -> GameArrays:
        """Every world's game state as arrays (`GameArrays`, read-only views of the engine's
        state: valid until the next `step` or `reset`)."""
        self._require_open("game_arrays()")
        if self._scenarios[0] is None:  # no episode yet (`reset` starts every world, the single env its one)
            raise RuntimeError("game_arrays() called before reset(); call env.reset() first")
        if self._arrays is None:  # an evaluation reads them three times a step
            v = self._views
            heading = self._leg_headings[np.arange(self.n_worlds), self._leg]
            heading.flags.writeable = False
            self._arrays = GameArrays(v["_pos"], v["_prev_pos"], v["_head"], v["_prev_v"], v["_prev_w"], v["_speed"],
                                      v["_tgt"], v["_prev_tgt"], v["_g_hat"], heading, v["_obstacles"], v["_costs"])
        return self._arrays

    def game_state(self, w: int) -> GameState:
        """World w's `GameState` at t_n (a new snapshot; `game_states()` shares them)."""
        self._require_open("game_state()")
        f = _frozen_copy
        return GameState(
            positions=f(self._pos[w]), prev_positions=f(self._prev_pos[w]), headings=f(self._head[w]),
            prev_v=f(self._prev_v[w]), prev_omega=f(self._prev_w[w]), target=f(self._tgt[w]),
            prev_target=f(self._prev_tgt[w]), target_heading=float(self._leg_headings[w, self._leg[w]]),
            obstacles=self._scenarios[w].obstacles, params=self.params, formation_offsets=self.config.formation_offsets,
            iref3=self._iref3,
        )

    def world(self, w: int) -> WorldView:
        """World w seen through the parts of the ParallelEnv API that controllers use
        (`unwrapped`, `possible_agents`, `params`, `game_state()`, the spaces), so that any
        policy of `baselines.policies` can act on it."""
        self._require_open("world()")
        return WorldView(self, self._world_index(w))

    def scenario(self, w: int) -> Any:
        """World w's current scenario (route, obstacles, arena)."""
        self._require_open("scenario()")
        return self._scenarios[w]

    def state(self) -> np.ndarray:
        """Every world's global state vector (B, state_layout.size), as `env.state()` — the
        same numbers as `build_state` of each world's `GameState` (tested), from the arrays."""
        self._require_open("state()")
        g = self.game_arrays()
        b, vmax = self.n_worlds, self.params.vmax
        parts = [g.positions.reshape(b, -1), np.stack([np.cos(g.headings), np.sin(g.headings)], axis=2).reshape(b, -1),
                 g.prev_v / vmax, g.prev_omega / OMEGA_MAX, g.target, g.prev_target,
                 np.stack([np.cos(g.route_heading), np.sin(g.route_heading)], axis=1), g.obstacles.reshape(b, -1)]
        return np.concatenate(parts, axis=1).astype(np.float32)

    def close(self) -> None:
        """Free every world's pymunk space; the env refuses every later call (its bodies are
        gone). Closing twice is harmless."""
        self._closed = True
        self._worlds = [None] * self.n_worlds
        self._scenarios = [None] * self.n_worlds
        self._spaces[:] = 0
        self._robots[:] = 0
        self._targets[:] = 0
        self._needs_space[:] = False
        self._states = self._arrays = None

    def _require_open(self, call: str) -> None:
        if self._closed:
            raise RuntimeError(f"{call} called on a closed BatchedEnv (close() freed its worlds); build a new one "
                               f"with batched_env(n_worlds, **env.config.kwargs())")


class WorldView:
    """One world of a `BatchedEnv` as a controller sees a single env (read-only)."""

    def __init__(self, batch: BatchedEnv, w: int) -> None:
        self.batch, self.index = batch, w
        self.possible_agents = batch.possible_agents
        self.params, self.n_robots = batch.params, batch.n_robots

    @property
    def unwrapped(self) -> WorldView:
        return self

    def game_state(self) -> GameState:
        return self.batch.game_states()[self.index]

    def state(self) -> np.ndarray:
        return build_state(self.game_state())

    def snapshot(self) -> WorldSnapshot:
        """This world's `BatchedEnv.snapshot`."""
        return self.batch.snapshot(self.index)

    @property
    def config(self) -> EnvConfig:
        return self.batch.config

    def observation_space(self, agent: str) -> spaces.Box:
        return self.batch.single_observation_space

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.batch.single_action_space


def _frozen_copy(a: np.ndarray) -> np.ndarray:
    out = a.copy()
    out.flags.writeable = False
    return out


def _read_only(a: np.ndarray) -> np.ndarray:
    view = a.view()
    view.flags.writeable = False
    return view


def batched_env(n_worlds: int, n_threads: int | None = None, **config: Any) -> BatchedEnv:
    """B worlds of one config stepped together (`BatchedEnv`) on `n_threads` threads (default:
    numba's count, every core unless the process set fewer); the config keys are `parallel_env`'s."""
    return BatchedEnv(n_worlds, n_threads=n_threads, **config)
