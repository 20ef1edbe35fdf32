"""The PettingZoo API: a thin `ParallelEnv` over the config record and the engine (the
batched engine with one world: physics, model reports and observations in one compiled call)."""

from __future__ import annotations

import copy
import warnings
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle, seeding
from pettingzoo import ParallelEnv
from pettingzoo.utils import parallel_to_aec

from . import model
from .batched import COST_TERM_NAMES, BatchedEnv, WorldSnapshot
from .config import ENV_METADATA, EnvConfig, agent_names, check_init_noise, coordinate_bound
from .validation import check_int
from .model import GameState
from .observations import ObservationLayout, StateLayout, build_state
from .params import Params
from .physics import CONTACT_KINDS
from .scenarios import Scenario, scenario_family

FLAT_COLLISION_KEYS = tuple(f"collisions_{kind}" for kind in CONTACT_KINDS)


def check_action(agent: str, action: Any) -> int:
    """An action is an integer (Python or numpy, or a 0-d integer array) in {0, 1, 2}: that
    integer, or a ValueError naming the agent and the value (the env's and `policy_api_test`'s check)."""
    if type(action) is int and 0 <= action <= 2:  # the common case, checked first
        return action
    value = action
    if isinstance(value, np.ndarray) and value.shape == () and np.issubdtype(value.dtype, np.integer):
        value = value.item()
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(
            f"action for {agent!r} must be an integer in {{0, 1, 2}}, got {action!r} "
            f"({type(action).__name__})"
        )
    if not 0 <= value <= 2:
        raise ValueError(f"action for {agent!r} must be in {{0, 1, 2}}, got {action!r}")
    return int(value)


class TargetTrackingEnv(ParallelEnv, EzPickle):
    """A team of cylindrical robots tracks a moving target robot among obstacles.

    ## Description
    The multi-robot target-tracking task of Inujima, Nakano and Hosokawa (2014), "Multi-Robot
    Coordination Using Switching of Methods for Deriving Equilibrium in Game Theory". N
    unicycle robots (discs of radius Dr = 0.09 m) follow a target robot that drives at
    vg = 0.017 m/s along a polyline route, keeping a formation around it while avoiding each
    other, the target and static disc obstacles (radius 0.10 m). Physics is pymunk: contacts
    are real and counted. Each control period dt = 0.1 s, a command computed at t_n acts only
    from t_n + T0 (T0 = 0.05 s); before that the previous command still acts. The model and
    every resolved gap of the paper are specified in docs/model.md; the equations live in
    `gt_tracking_env.model`. docs/environment.md is this card with PettingZoo's summary table
    and the version history (registered as `gt_tracking/TargetTracking-v0`).

    ## Action space
    `Discrete(3)` per robot: d ∈ {0, 1, 2} selects the turn rate ω ∈ (−π/6, 0, +π/6) rad/s
    (Eq. 8). The translational speed is not chosen: Eq. 9 derives it from the distance to
    the predicted target (it is in the observation as `speed`).

    ## Observation space
    A float32 `Box` of size `13 + 2R + 3K` per robot (R = N − 1 other robots), egocentric (x
    along the robot's heading), distances in metres; see `ObservationLayout` (named slices in
    `env.observation_layout.slices`): heading (cos, sin), previous command (v/vmax, ω/(π/6)),
    this step's speed (v/vmax), target, predicted target, own formation slot, team centre,
    other robots, and the K nearest obstacles as (x, y, present) padded with zeros. Options:
    `observe_robots=k` observes the k nearest other robots (R = k, nearest first, plus a mask of
    k); `observation="team"` adds each observed robot's heading and previous command (4R). Bounds
    are finite: the arena is walled, so no relative position exceeds `distance_bound`.
    `state()` gives a world-frame vector for centralised critics (`StateLayout`).

    ## Rewards
    `reward_i = −I_i` on the realised state after the step (Eqs. 14-18 with the real
    positions of robots, target and team centre, and the slot about the real target along its
    route heading): `I_i = K1·I1 + K2·I2 + K3·I3 + K4·I4` for collision avoidance, team
    cohesion, target following and formation. `infos[agent]` has `cost`, the four terms
    (`cost_terms`), `collisions` this step by kind (robot, target, obstacle, wall),
    `distance_to_target` [m] and `TimeLimit.truncated`, at `reset` (for the start) as at
    every step; `info_format="flat"` gives the same numbers under flat keys.

    ## Starting state
    The target at its route's first point heading along the first leg; robots in their
    formation slots facing the same way, jittered by uniform noise of ±`init_noise` m per
    coordinate (seeded by `reset`). Previous positions equal current ones and the previous
    command is (0, 0). `scenario="random"` draws a new route and obstacles at every reset.
    `reset(seed=s)` also seeds each agent's action and observation space (as PettingZoo's
    envs do), so `action_space(agent).sample()` repeats with the seed.

    ## Episode end
    Termination when the target reaches the end of its route (paper scenario: 5,502 steps);
    truncation after `max_cycles` steps. All agents finish together and leave `env.agents`.

    ## Arguments
    The keys of `EnvConfig` (checked there; `env.config` holds the record): `scenario`
    ("paper" | "random", or any registered family), `n_robots` (1-64, default 3),
    `n_obstacles` (random scenario only, default 2), `max_cycles` (default 6000),
    `render_mode` (None | "human" | "rgb_array"), `init_noise` (m, in [0, 1], default 0),
    `params` (a `Params` or a dict of its fields; defaults are Table 1), `formation` (None:
    regular N-gon of radius 0.78 m, rings of robots above N = 27 (`model.default_formation`);
    a number: N-gon of that radius; or an (N, 2) array of offsets in the target's frame), `substeps` (physics substeps per dt, default 10),
    `obs_obstacles` (K, default 4), `observe_robots` (None: every other robot, in index order;
    k: the k nearest with a mask, so one policy fits any N), `observation` ("local" (default)
    or "team": add the observed robots' headings and previous commands, what the controllers
    read), `info_format` ("nested" (default) or "flat": numbers
    only, `I1`.. and `collisions_<kind>` keys, for TorchRL and BenchMARL), `camera` ("auto":
    the whole arena when it is small, else follow the team; "arena"; "follow"), `task`
    ("paper" (default): Table 1 for every N; "large_team": from N = 6 the weights, kp, Ith, the
    rings' spacing and, with rings, the target's speed follow N by the rules of `gt_tracking_env.tasks`, so the controllers hold
    the formation; `params` are what the rules start from).

    ## Snapshots
    `snapshot()` / `restore(snapshot)` branch the episode at a cost that does not grow with its
    length (for planners and tree search); `BatchedEnv.restore(snapshot, worlds)` copies one
    into many worlds of a batched engine. What chipmunk carries between steps travels with it
    (see `BatchedEnv.restore`), so the same actions give the same trajectory.

    ## Rendering
    `render_mode="rgb_array"` frames (1280 × 720) show the arena (walls, scale bar, route,
    obstacles, robots numbered in the evaluation figures' colours with trails and lines to
    their slots, team centre, target, contact rings) and a panel: step, simulated time, each
    robot's cost with I_MAX and Ith, contacts so far, and a controller's mode and leader passed
    through `env.unwrapped.set_overlay(policy.info)`. `"human"` shows the same in a window.
    """

    metadata = ENV_METADATA

    def __init__(
        self,
        scenario: str = "paper",
        n_robots: int = 3,
        n_obstacles: int | None = None,
        max_cycles: int = 6000,
        render_mode: str | None = None,
        init_noise: float = 0.0,
        params: Params | Mapping[str, Any] | None = None,
        formation: float | np.ndarray | None = None,
        substeps: int = 10,
        obs_obstacles: int = 4,
        observe_robots: int | None = None,
        observation: str = "local",
        info_format: str = "nested",
        camera: str = "auto",
        task: str = "paper",
    ) -> None:
        keys = dict(
            scenario=scenario, n_robots=n_robots, n_obstacles=n_obstacles, max_cycles=max_cycles,
            render_mode=render_mode, init_noise=init_noise, params=params, formation=formation,
            substeps=substeps, obs_obstacles=obs_obstacles, observe_robots=observe_robots, observation=observation,
            info_format=info_format, camera=camera, task=task,
        )
        EzPickle.__init__(self, **keys)
        config = EnvConfig(**keys)
        self.config = config
        self.scenario_family = scenario_family(config.scenario)
        self.scenario_name = config.scenario
        self.n_robots = config.n_robots
        self.n_obstacles = config.n_obstacles
        self.max_cycles = config.max_cycles
        self.render_mode = config.render_mode
        self.init_noise = config.init_noise  # may be changed between episodes
        self.params = config.params
        self.formation_offsets = config.formation_offsets
        self.substeps = config.substeps
        self.obs_obstacles = config.obs_obstacles
        self.info_format = config.info_format
        self.camera = config.camera

        self.possible_agents = agent_names(self.n_robots)
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}

        # Every point the env reports lies within this box, so the spaces' bounds are finite.
        self.coordinate_bound = coordinate_bound(self.formation_offsets, self.params)
        self.distance_bound = 2.0 * self.coordinate_bound
        self.observation_layout = ObservationLayout(self.n_robots, self.obs_obstacles, config.observe_robots,
                                                    config.observation == "team")
        self.state_layout = StateLayout(self.n_robots, self.n_obstacles)
        self.observation_spaces = {
            a: self.observation_layout.space(self.distance_bound) for a in self.possible_agents
        }
        self.action_spaces = {a: spaces.Discrete(3) for a in self.possible_agents}
        self.state_space = self.state_layout.space(self.coordinate_bound)

        self.np_random, self.np_random_seed = seeding.np_random(None)
        # the physics, the model's reports and the observations: the batched engine, one world
        self._engine = BatchedEnv(1, **config.replace(render_mode=None).kwargs())
        self._scenario: Scenario | None = None
        self._renderer = None
        self._step_count = 0
        self._state: GameState | None = None
        self._episode: dict[str, Any] | None = None
        self._overlay: dict[str, Any] = {}
        self._last_step: tuple[list[float], np.ndarray] = ([], np.zeros((self.n_robots, len(CONTACT_KINDS)), np.int64))

    # --- copying -----------------------------------------------------------------------

    _EPISODE_STATE = ("_engine", "_scenario", "_state", "_renderer")

    def __getstate__(self) -> dict[str, Any]:
        """`copy.deepcopy(env)` and pickle continue the episode exactly.

        A copy of the pymunk space is not exact (its broad phase finds contact pairs in
        another order, which moves robots in contact by ~1e-6 m at the next step), so the copy
        keeps the episode's start (the random generator as it was at `reset`, the start jitter)
        and every action since, and replays them: bit-identical, at one step's cost per step
        played (about 35 µs at N = 3). An open renderer is left behind."""
        state = {k: v for k, v in self.__dict__.items() if k not in self._EPISODE_STATE}
        if self._episode is not None:  # the chain of actions as a list (a deep chain would exhaust recursion)
            state["_episode"] = {**self._episode, "turns": _unrolled(self._episode["turns"])}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._scenario = self._state = self._renderer = None
        self._engine = BatchedEnv(1, **self.config.replace(render_mode=None).kwargs())
        episode = state.get("_episode")
        if episode is not None:
            self._start_episode(copy.deepcopy(episode["rng"]), episode["init_noise"])
            chain = None
            for turns in episode["turns"]:
                self._advance(turns)
                chain = (turns, chain)
            self._episode = {**episode, "turns": chain}

    # --- snapshots ---------------------------------------------------------------------

    def snapshot(self) -> EnvSnapshot:
        """The episode's state now, for `restore` (this env or another of the same config) and
        for `BatchedEnv.restore` (a planner's worlds): the world (`BatchedEnv.snapshot`: what
        chipmunk carries between steps included), the step count, the random generator and what
        a copy replays. Costs the same late in an episode as early (about 20 µs at N = 3)."""
        self._require_reset("snapshot")
        return EnvSnapshot(self._engine.snapshot(0), self._state, self._step_count, bool(self.agents), self._episode,
                           self._last_step)

    def restore(self, snapshot: EnvSnapshot) -> None:
        """Continue from `snapshot` (of `snapshot()`): the same actions give the same trajectory
        as after the snapshot was taken — bit for bit in free space, within ~1e-15 m once
        several contacts meet (see `BatchedEnv.restore`). A copy of the env (`deepcopy`,
        pickle) then replays the restored episode from its start."""
        if not isinstance(snapshot, EnvSnapshot):
            raise TypeError(f"snapshot must be an EnvSnapshot (of env.snapshot()), got {type(snapshot).__name__}")
        self._engine.restore(snapshot.world, 0)
        self._scenario = self._engine.scenario(0)
        self._state = snapshot.state  # frozen: shared, not copied
        self._step_count = snapshot.step_count
        self.agents = list(self.possible_agents) if snapshot.running else []
        if snapshot.episode.get("rng_after_start") is not (self._episode or {}).get("rng_after_start"):
            # another episode's: its generator as it was after that episode's start
            self.np_random.bit_generator.state = snapshot.episode["rng_after_start"]
        self._episode = snapshot.episode
        self._last_step = snapshot.last_step

    # --- PettingZoo API -----------------------------------------------------------------

    def observation_space(self, agent: str) -> spaces.Box:
        self._agent_index(agent, self.possible_agents)
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        self._agent_index(agent, self.possible_agents)
        return self.action_spaces[agent]

    def _agent_index(self, agent: Any, allowed: list[str]) -> int:
        if agent not in self._index or agent not in allowed:
            raise ValueError(f"unknown agent {agent!r}; expected one of {allowed}")
        return self._index[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        if seed is not None:
            # numpy integers as Gymnasium's envs take them; gymnasium's seeding wants a Python int
            seed = check_int("seed", seed, 0)
            self.np_random, self.np_random_seed = seeding.np_random(seed)
            self._seed_spaces(seed)
        init_noise = self.init_noise
        if options is not None and not isinstance(options, Mapping):
            raise ValueError(f"options must be a dict (or None), got {options!r}")
        if options:
            unknown = set(options) - {"init_noise"}
            if unknown:  # a warning, not an error: generic tools (PettingZoo's tests) pass extras
                warnings.warn(f"reset() ignores unknown options {sorted(unknown)}; known: ['init_noise']", stacklevel=2)
            init_noise = check_init_noise(options.get("init_noise", init_noise))
        # what a copy needs to rebuild this episode exactly (see __getstate__)
        # "turns": every action since, as a chain (turns, earlier chain), shared by snapshots
        self._episode = {"rng": copy.deepcopy(self.np_random), "init_noise": init_noise, "turns": None}
        self._start_episode(self.np_random, init_noise)
        # the generator is not drawn from again until the next reset: its state belongs to the episode
        self._episode["rng_after_start"] = self.np_random.bit_generator.state
        self._step_count = 0
        self.agents = list(self.possible_agents)
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        observations = self._observations()
        # the same keys as step's (TorchRL builds its info spec from reset): costs of the start
        no_contacts = np.zeros((self.n_robots, len(CONTACT_KINDS)), dtype=np.int64)
        costs, infos = self._infos(no_contacts, False)
        self._last_step = (costs, no_contacts)
        if self.render_mode == "human":
            self.render()
        return observations, infos

    def _seed_spaces(self, seed: int) -> None:
        """Each agent's action and observation space gets its own stream derived from the
        reset's seed (as PettingZoo's envs seed theirs), so `action_space(a).sample()` after
        `reset(seed=s)` is reproducible; independent of the episode's own generator."""
        streams = np.random.SeedSequence([seed, 0x5ACE5]).generate_state(2 * self.n_robots, dtype=np.uint32)
        for i, agent in enumerate(self.possible_agents):
            self.action_spaces[agent].seed(int(streams[2 * i]))
            self.observation_spaces[agent].seed(int(streams[2 * i + 1]))

    def step(self, actions: Mapping[str, Any]):
        if self._state is None:
            raise RuntimeError("step() called before reset(); call env.reset() first")
        if not self.agents:
            raise RuntimeError("step() called after the episode ended; call env.reset() to start a new one")
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a dict {{agent: action}}, got {type(actions).__name__}")
        unknown = [a for a in actions if a not in self.agents]
        if unknown:
            raise ValueError(f"unknown agent(s) {unknown!r} in actions; expected {self.agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing action(s) for {missing}; every agent in {self.agents} must act")
        turns = [check_action(a, actions[a]) for a in self.possible_agents]
        self._episode = {**self._episode, "turns": (turns, self._episode["turns"])}  # a snapshot keeps the old one
        contacts = self._advance(turns)
        self._step_count += 1

        terminated = bool(self._engine.finished[0])
        truncated = (not terminated) and self._step_count >= self.max_cycles
        observations = self._observations()
        costs, infos = self._infos(contacts, truncated)
        self._last_step = (costs, contacts)  # for the rendered panel
        rewards = {a: -cost for a, cost in zip(self.possible_agents, costs)}
        terminations = dict.fromkeys(self.possible_agents, terminated)
        truncations = dict.fromkeys(self.possible_agents, truncated)
        if terminated or truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _start_episode(self, rng: np.random.Generator, init_noise: float) -> None:
        """A new scenario and world from `rng`, and the first `GameState`."""
        self._engine.start_world(0, rng, init_noise)
        self._scenario = self._engine.scenario(0)
        self._snapshot()

    def _advance(self, turns: list[int]) -> np.ndarray:
        """One control period: the speed Eq. 9 commands (as the robots estimate it) with the
        chosen turn rates (Eq. 8), on the one-world engine; returns the contacts that began."""
        contacts = self._engine.advance(np.array([turns], dtype=np.int64))[0].copy()
        self._snapshot()
        return contacts

    def _infos(self, contacts: np.ndarray, truncated: bool) -> tuple[list[float], dict]:
        """Each robot's realised cost at the current state (the reward is its negative) and its info dict: `cost`,
        the terms I1..I4, contacts by kind, distance to the target and `TimeLimit.truncated`,
        nested (`cost_terms`, `collisions` dicts) or flat (`I1`, `collisions_robot`, ...) as
        `info_format` says."""
        engine = self._engine  # its reports are `model.realised_cost_terms` etc. of the state
        costs = engine.costs[0].tolist()
        infos = {}
        rows = zip(self.possible_agents, costs, engine.terms[0].tolist(), contacts.tolist(), engine.distance[0].tolist())
        if self.info_format == "nested":
            for a, cost, term, contact, dist in rows:
                infos[a] = {
                    "cost": cost,
                    "cost_terms": dict(zip(COST_TERM_NAMES, term)),
                    "collisions": dict(zip(CONTACT_KINDS, contact)),
                    "distance_to_target": dist,
                    "TimeLimit.truncated": truncated,
                }
        else:
            for a, cost, term, contact, dist in rows:
                infos[a] = {
                    "cost": cost, **dict(zip(COST_TERM_NAMES, term)),
                    **dict(zip(FLAT_COLLISION_KEYS, contact)),
                    "distance_to_target": dist, "TimeLimit.truncated": truncated,
                }
        return costs, infos

    def _observations(self) -> dict[str, np.ndarray]:
        obs = self._engine.observations[0].copy()  # `build_observations(state, layout)`, computed by the engine
        return {a: obs[i] for i, a in enumerate(self.possible_agents)}

    def state(self) -> np.ndarray:
        self._require_reset("state")
        return build_state(self.game_state())

    def game_state(self) -> GameState:
        """A frozen snapshot of what the robots know at t_n (the camera model of docs/model.md)."""
        self._require_reset("game_state")
        assert self._state is not None
        return self._state

    def _snapshot(self) -> GameState:
        """The world's kinematics with the episode's constants, as the next `GameState`."""
        self._state = self._engine.game_state(0)
        return self._state

    @property
    def engine(self) -> BatchedEnv:
        """The batched engine of one world this env steps on: for reading its world 0 with
        the batched tools (`BatchPolicy`, `joint_action_regrets`); stepping it is the env's job."""
        self._require_reset("engine")
        return self._engine

    @property
    def scenario(self) -> Scenario:
        """The current episode's scenario (route, obstacles, arena)."""
        self._require_reset("scenario")
        assert self._scenario is not None
        return self._scenario

    def _require_reset(self, what: str) -> None:
        if self._state is None:
            raise RuntimeError(f"{what}() called before reset(); call env.reset() first")

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            import gymnasium

            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        self._require_reset("render")
        from .rendering import Frame, Renderer

        if self._renderer is None:
            s = self.scenario
            self._renderer = Renderer(
                s.waypoints, s.obstacles, s.arena, self.params.Dr, self.params.obstacle_radius,
                self.render_mode, self.metadata["render_fps"], camera=self.camera,
            )
        state = self.game_state()
        costs, contacts = self._last_step
        frame = Frame(
            positions=state.positions,
            headings=state.headings,
            target=state.target,
            slots=model.realised_slots(state),
            centre=model.team_centre(state.positions),
            step=self._step_count,
            time=self._step_count * self.params.dt,
            costs=np.asarray(costs),
            contacts=contacts.sum(axis=1) > 0,
            threshold=self.params.Ith,
            overlay=self._overlay,
        )
        return self._renderer.draw(frame)

    def set_overlay(self, info: Mapping[str, Any] | None) -> None:
        """What a controller wants shown in the rendered panel (its `info`: `mode`, `leader`,
        `messages`, and optionally `policy`, its name); None clears it. The env never imports
        a policy: the caller passes it, e.g. `env.unwrapped.set_overlay({"policy": p.name,
        **p.info})` after `p.act(...)`. Ignored unless rendering."""
        if info is not None and not isinstance(info, Mapping):
            raise ValueError(f"overlay must be a mapping (a policy's info) or None, got {info!r}")
        self._overlay = dict(info) if info is not None else {}

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class EnvSnapshot(NamedTuple):
    """A single env's state at one step (`TargetTrackingEnv.snapshot`)."""

    world: WorldSnapshot  #: the world's state, as `BatchedEnv.snapshot` gives it
    state: GameState  #: `game_state()` then (frozen)
    step_count: int  #: steps since `reset`
    running: bool  #: whether the episode had not ended
    episode: dict  #: what a copy replays (the generator at `reset`, the start jitter, the actions
    #: since) and the generator's state after the start (the next `reset` without a seed draws from it)
    last_step: tuple  #: the last step's costs and contacts (the rendered panel's)


def _unrolled(chain: tuple | None) -> list:
    """The actions of a chain (turns, earlier chain), first first."""
    out = []
    while chain is not None:
        out.append(chain[0])
        chain = chain[1]
    return out[::-1]


def parallel_env(**config: Any) -> TargetTrackingEnv:
    """The native `ParallelEnv` (see `TargetTrackingEnv` for the config keys)."""
    return TargetTrackingEnv(**config)


def env(**config: Any):
    """The AEC form (`parallel_to_aec`, which adds PettingZoo's order-enforcing wrapper)."""
    return parallel_to_aec(parallel_env(**config))


def first_use_workload() -> None:
    """What a first use compiles (`first_use`'s helper runs it): a single env's and a small
    batch's reset and step, each step compiling both paths (free space and pymunk's contacts),
    and a snapshot restored."""
    from .batched import batched_env

    single = parallel_env()
    single.reset(seed=0)
    single.step({agent: 1 for agent in single.agents})
    single.restore(single.snapshot())
    batch = batched_env(n_worlds=2)
    batch.reset(seed=0)
    batch.step(np.ones((2, batch.n_robots), dtype=np.int64))
