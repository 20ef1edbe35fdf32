"""The batched engine: against the readable physics (`physics.World` stepped stage by stage,
the model's functions, the observation builder) — bit-identical in free space, within 1e-9 m
after contacts —, the seeding rule against single envs (one engine: bit for bit, contacts and
auto-resets included), its infos, game states, adapters and input checks."""

import re

import numpy as np
import pytest

import gt_tracking_env
from gt_tracking_env import batched_env
from gt_tracking_env.physics import CONTACT_KINDS

CONFIGS = {
    "paper-3": dict(scenario="paper", n_robots=3, init_noise=0.05),
    "random-1": dict(scenario="random", n_robots=1, n_obstacles=8, init_noise=0.05, max_cycles=700),
    # slots 0.35 m apart around the target: robots bump into each other and the target
    "random-3-crowded": dict(scenario="random", n_robots=3, n_obstacles=12, init_noise=0.05, formation=0.2,
                             max_cycles=450),
    "random-8": dict(scenario="random", n_robots=8, n_obstacles=4, init_noise=0.05, max_cycles=300),
    # one long episode with many contacts: chipmunk's order after free-space periods shows here
    "random-3-crowded-long": dict(scenario="random", n_robots=3, n_obstacles=12, init_noise=0.05, formation=0.2,
                                  max_cycles=10**6),
}


def stacked(d, agents):
    return np.stack([d[a] for a in agents])


@pytest.mark.parametrize("name", list(CONFIGS))
def test_worlds_equal_single_envs_seeded_s_plus_k(name):
    cfg, n_worlds, seed, steps = CONFIGS[name], 3, 20, 1000
    batch = batched_env(n_worlds, **cfg)
    envs = [gt_tracking_env.parallel_env(**cfg) for _ in range(n_worlds)]
    obs, infos = batch.reset(seed=seed)
    for k, env in enumerate(envs):
        single, single_infos = env.reset(seed=seed + k)
        assert np.array_equal(obs[k], stacked(single, env.possible_agents))
        assert np.array_equal(infos["cost"][k], [single_infos[a]["cost"] for a in env.possible_agents])
    rng = np.random.default_rng(1)
    contacts = resets = 0
    worst = 0.0
    for _ in range(steps):
        actions = rng.integers(0, 3, (n_worlds, cfg["n_robots"]))
        obs, rewards, terminated, truncated, infos = batch.step(actions)
        for k, env in enumerate(envs):
            agents = env.possible_agents
            o, r, te, tr, i = env.step({a: int(actions[k, j]) for j, a in enumerate(agents)})
            assert terminated[k] == te[agents[0]] and truncated[k] == tr[agents[0]]
            assert np.array_equal(rewards[k], [r[a] for a in agents])
            for kind in CONTACT_KINDS:
                assert np.array_equal(infos[f"collisions_{kind}"][k], [i[a]["collisions"][kind] for a in agents])
            assert np.array_equal(infos["distance_to_target"][k], [i[a]["distance_to_target"] for a in agents])
            contacts += sum(sum(i[a]["collisions"].values()) for a in agents)
            if te[agents[0]] or tr[agents[0]]:
                assert infos["_final_obs"][k] and np.array_equal(infos["final_obs"][k], stacked(o, agents))
                resets += 1
                o, _ = env.reset()  # the world's next episode continues its own generator
            else:
                assert not infos["_final_obs"][k]
                positions = env.unwrapped.game_state().positions
                worst = max(worst, float(np.abs(batch.game_states()[k].positions - positions).max()))
            assert np.array_equal(obs[k], stacked(o, agents))
    assert worst == 0.0  # the single env runs on this engine: the same bits (the bound is 1e-9 m)
    if name.startswith("random-3-crowded") or name == "random-8":
        assert contacts > 0, "the configuration meant to cause contacts caused none"
    if name in ("random-1", "random-3-crowded", "random-8"):
        assert resets >= 3


class ReferenceWorld:
    """One world stepped by the readable physics, as the env stepped it before the engine:
    `physics.World`'s stages (pymunk at every substep), Eq. 9 from `GameState.estimates`,
    `observations.build_observations` and `model.realised_costs`."""

    def __init__(self, cfg, seed):
        from gymnasium.utils import seeding

        from gt_tracking_env import EnvConfig
        from gt_tracking_env.observations import ObservationLayout
        from gt_tracking_env.physics import World
        from gt_tracking_env.scenarios import initial_poses, scenario_family

        self.c = c = EnvConfig(**cfg)
        self.rng = seeding.np_random(seed)[0]
        self.layout = ObservationLayout(c.n_robots, c.obs_obstacles)
        self.family, self.World, self.initial_poses = scenario_family(c.scenario), World, initial_poses
        self.start()

    def start(self):
        c = self.c
        scenario = self.family.build(self.rng, c.n_obstacles, c.formation_offsets)
        positions, headings = self.initial_poses(scenario, c.formation_offsets, c.params, self.rng, c.init_noise)
        self.world = self.World(scenario, c.params, positions, headings, c.substeps)
        self.steps = 0

    def state(self):
        from gt_tracking_env.model import GameState

        c = self.c
        return GameState(*self.world.kinematics(), obstacles=self.world.obstacles, params=c.params,
                         formation_offsets=c.formation_offsets, iref3=c.params.iref3(c.n_robots))

    def step(self, turns):
        from gt_tracking_env import model
        from gt_tracking_env.observations import build_observations

        contacts = self.world.step(self.state().estimates.speed, [model.OMEGAS[d] for d in turns])
        self.steps += 1
        state = self.state()
        ended = self.world.target_finished or self.steps >= self.c.max_cycles
        return build_observations(state, self.layout), model.realised_costs(state), contacts, ended


@pytest.mark.parametrize("name", ["paper-3", "random-3-crowded-long", "random-8"])
def test_engine_equals_the_readable_physics(name):
    cfg, n_worlds, seed = CONFIGS[name], 3, 20
    batch = batched_env(n_worlds, **cfg)
    batch.reset(seed=seed)
    refs = [ReferenceWorld(cfg, seed + k) for k in range(n_worlds)]
    rng = np.random.default_rng(1)
    worst, contacts, identical, built_late = 0.0, 0, True, 0
    for _ in range(1000):
        actions = rng.integers(0, 3, (n_worlds, cfg["n_robots"]))
        had_space = batch.has_space.copy()
        obs, rewards, terminated, truncated, infos = batch.step(actions)
        for k, ref in enumerate(refs):
            built_late += bool(ref.steps > 0 and not had_space[k] and batch.has_space[k])  # mid-episode, lazily
            ref_obs, ref_costs, ref_contacts, ended = ref.step(actions[k])
            assert ended == (terminated[k] or truncated[k])
            contacts += int(ref_contacts.sum())
            mine = np.stack([infos[f"collisions_{kind}"][k] for kind in CONTACT_KINDS], axis=-1)
            np.testing.assert_array_equal(mine, ref_contacts)  # the same contacts begun, by robot and kind
            if ended:
                np.testing.assert_allclose(infos["final_obs"][k], ref_obs, rtol=0, atol=1e-6)
                ref.start()
                continue
            positions = batch.game_states()[k].positions
            worst = max(worst, float(np.abs(positions - ref.world.positions).max()))
            np.testing.assert_allclose(obs[k], ref_obs, rtol=0, atol=1e-6)
            np.testing.assert_allclose(-rewards[k], ref_costs, rtol=1e-9)
            identical &= bool(np.array_equal(positions, ref.world.positions) and np.array_equal(obs[k], ref_obs))
    assert worst <= 1e-9  # the bound: after contacts chipmunk's internal order may differ (~1e-15 m)
    if name == "paper-3":
        assert identical and contacts == 0  # free space all along: the same bits
        assert not batch.has_space.any()  # and no world ever needed its pymunk space
    else:
        assert contacts > 0 and built_late > 0  # worlds that built their space mid-episode are among them


def test_game_states_equal_the_single_envs():
    cfg = CONFIGS["random-8"]
    batch = batched_env(2, **cfg)
    batch.reset(seed=5)
    env = gt_tracking_env.parallel_env(**cfg)
    env.reset(seed=6)
    actions = np.random.default_rng(0).integers(0, 3, (2, 8))
    for _ in range(40):
        batch.step(actions)
        env.step({a: int(actions[1, j]) for j, a in enumerate(env.possible_agents)})
    mine, theirs = batch.game_states()[1], env.unwrapped.game_state()
    for field in ("positions", "prev_positions", "headings", "prev_v", "prev_omega", "target", "prev_target",
                  "obstacles", "formation_offsets", "iref3"):
        assert np.array_equal(getattr(mine, field), getattr(theirs, field)), field
    assert mine.target_heading == theirs.target_heading
    np.testing.assert_array_equal(batch.state()[1], env.state())
    assert batch.state_space.contains(batch.state()[0])


def test_infos_and_spaces():
    batch = batched_env(4, scenario="random", n_robots=3, max_cycles=5)
    obs, infos = batch.reset(seed=0)
    assert obs.shape == (4, 3, batch.observation_layout.size) and obs.dtype == np.float32
    assert all(batch.single_observation_space.contains(o) for o in obs.reshape(-1, obs.shape[-1]))
    keys = {"cost", "I1", "I2", "I3", "I4", "distance_to_target", "episode_step", "final_obs", "_final_obs",
            *(f"collisions_{k}" for k in CONTACT_KINDS)}
    assert set(infos) == keys
    for _ in range(5):
        obs, rewards, terminated, truncated, infos = batch.step(np.ones((4, 3), dtype=np.int64))
    assert rewards.shape == (4, 3) and np.array_equal(rewards, -infos["cost"])
    assert truncated.all() and not terminated.any() and infos["_final_obs"].all()
    assert np.array_equal(infos["episode_step"], [5] * 4)  # the step that ended; the worlds restarted
    np.testing.assert_allclose(infos["cost"], 1.8 * infos["I1"] + 7 * infos["I2"] + 11 * infos["I3"] + 2 * infos["I4"])
    _, _, _, truncated, infos = batch.step(np.ones((4, 3), dtype=np.int64))
    assert not truncated.any() and np.array_equal(infos["episode_step"], [1] * 4)


def test_the_state_views_are_read_only_and_current():
    batch = batched_env(2, scenario="random", n_robots=3, max_cycles=5)
    obs, infos = batch.reset(seed=0)
    obs, _, _, _, infos = batch.step(np.ones((2, 3), dtype=np.int64))
    views = {"observations": obs, "costs": infos["cost"], "distance": infos["distance_to_target"],
             "terms": np.stack([infos[f"I{k}"] for k in range(1, 5)], axis=-1), "finished": np.zeros(2, bool),
             "contacts": np.stack([infos[f"collisions_{k}"] for k in CONTACT_KINDS], axis=-1)}
    for name, expected in views.items():
        view = getattr(batch, name)
        assert np.array_equal(view, expected), name  # the engine's state now, not a stale copy
        assert not view.flags.writeable, name
        with pytest.raises(AttributeError, match=f"{name} is a read-only view"):
            setattr(batch, name, view)
    assert "(B, N)" in type(batch).costs.__doc__  # the class attribute keeps its documentation


def test_unseeded_worlds_differ():
    batch = batched_env(3, scenario="random")
    batch.reset()
    starts = [s.target.tolist() + s.obstacles.ravel().tolist() for s in batch.game_states()]
    assert len({tuple(s) for s in starts}) == 3


@pytest.mark.parametrize("actions,match", [
    (np.ones((2, 2), dtype=int), r"shape \(n_worlds, n_robots\) = \(2, 3\), got shape \(2, 2\)"),
    (np.ones(6, dtype=int), r"got shape \(6,\)"),
    (np.ones((2, 3)), "dtype float64"),
    (np.ones((2, 3), dtype=bool), "dtype bool"),
    (np.full((2, 3), 3), r"in \{0, 1, 2\}, got 3"),
    (np.full((2, 3), -1), r"got -1"),
    (np.array([[0, 1, 2], [2, 1, -128]], dtype=np.int8), r"got -128"),
    (np.full((2, 3), 2**64 - 1, dtype=np.uint64), r"got 18446744073709551615"),  # -1 once cast to int64
    ([[0, 1, "x"], [0, 1, 2]], "dtype <U21"),
    (np.ones((2, 3), dtype="timedelta64[s]"), "dtype timedelta64"),
    (np.ma.masked_array(np.ones((2, 3), dtype=int), mask=[[1, 0, 0], [0, 0, 0]]), "got a masked array"),
])
def test_bad_actions_are_refused(actions, match):
    batch = batched_env(2)
    batch.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        batch.step(actions)


def test_bad_construction_and_order():
    for bad in (0, -1, 1.5, True, 70_000, "4"):
        with pytest.raises(ValueError, match="n_worlds"):
            batched_env(bad)
    with pytest.raises(ValueError, match="render_mode must be None"):
        batched_env(2, render_mode="rgb_array")
    with pytest.raises(ValueError, match="n_robots"):
        batched_env(2, n_robots=0)
    with pytest.raises(RuntimeError, match="before reset"):
        batched_env(2).step(np.ones((2, 3), dtype=int))
    with pytest.raises(ValueError, match="seed"):
        batched_env(2).reset(seed=-1)
    import copy
    import pickle

    with pytest.raises(TypeError, match="cannot be copied or pickled"):
        copy.deepcopy(batched_env(2))
    with pytest.raises(TypeError, match="cannot be copied or pickled"):
        pickle.dumps(batched_env(2))


# --- controllers for every world, and whole evaluations on the batched engine --------------


@pytest.mark.parametrize("name,cfg", [
    ("switching", CONFIGS["paper-3"]),
    ("nash(method=best_response)", dict(scenario="random", n_robots=9, init_noise=0.05)),
    ("team_optimum", CONFIGS["random-3-crowded"]),
    ("stackelberg(leader_from=realised)", CONFIGS["random-8"]),
])
def test_batch_policy_equals_per_world_policies(name, cfg):
    from baselines.batch import BatchPolicy
    from baselines.policies import make_policy

    batch = batched_env(3, **cfg)
    controller = BatchPolicy(name, 3)
    obs, _ = batch.reset(seed=4)
    controller.reset(seed=4)
    envs, policies = [gt_tracking_env.parallel_env(**cfg) for _ in range(3)], [make_policy(name) for _ in range(3)]
    single = [e.reset(seed=4 + k)[0] for k, e in enumerate(envs)]
    for _ in range(60):
        actions = controller.act(obs, batch)
        for k, (env, policy) in enumerate(zip(envs, policies)):
            joint = policy.act(single[k], env)
            assert actions[k].tolist() == [joint[a] for a in env.possible_agents]
            assert controller.infos[k]["mode"] == policy.info["mode"]
            single[k] = env.step(joint)[0]
        obs, *_ = batch.step(actions)
    with pytest.raises(ValueError, match="batch has 3 worlds; this BatchPolicy serves 2"):
        BatchPolicy(name, 2).act(obs, batch)


def test_batched_evaluation_rows_equal_the_sequential_ones(monkeypatch):
    from dataclasses import replace

    from gt_tracking_harness import episodes
    from gt_tracking_harness.episodes import EpisodeSpec, run_batched, run_episode
    from gt_tracking_env import EnvConfig

    env = EnvConfig(scenario="random", n_robots=3, n_obstacles=6, max_cycles=250)
    import importlib.util

    # a rule, one generator per world, and (where torch is: not in the floor venv) observations
    policies = ("nash", "random") + (("actor:shipped-n3",) if importlib.util.find_spec("torch") else ())
    specs = [EpisodeSpec(p, f"seed-{k}", k, 0.05, env) for p in policies for k in (3, 4, 5, 7)]
    # seed 7 and the canonical episodes (no jitter, seed 0) ride along in the seeds 3-5 batch of
    # their policy, the last canonical alone (its env differs)
    specs += [EpisodeSpec(p, "canonical", 0, 0.0, env, record=True) for p in policies]
    specs.append(EpisodeSpec("switching", "canonical", 0, 0.0, replace(env, max_cycles=120), record=True))
    sizes, run_batch = [], episodes._run_batch
    monkeypatch.setattr(episodes, "_run_batch", lambda *task: sizes.append(len(task[-1])) or run_batch(*task))
    done = []
    batched = run_batched(specs, on_done=lambda spec, result: done.append(spec))
    assert sorted(sizes) == [1] + [5] * len(policies), "each policy's lone specs should ride along in its batch"
    assert len(done) == len(specs)
    for spec, result in zip(specs, batched):
        expected = run_episode(spec)
        mine = {k: v for k, v in result.metrics.items() if k != "decision_time_ms"}
        theirs = {k: v for k, v in expected.metrics.items() if k != "decision_time_ms"}
        assert mine == theirs, spec
        for key in expected.traces:
            np.testing.assert_array_equal(result.traces[key], expected.traces[key])


@pytest.mark.parametrize("cfg", [
    dict(scenario="random", n_obstacles=0, obs_obstacles=0),
    dict(scenario="random", params={"T0": 0.0}, substeps=4),
    dict(scenario="random", n_robots=64, n_obstacles=3, init_noise=0.02, max_cycles=60),
    dict(scenario="paper", params={"Ith": 8.0, "K1": 2.0}, formation=[[-0.6, 0.0], [0.0, 0.6], [0.0, -0.6]]),
    dict(scenario="random", n_robots=5, observe_robots=3, observation="team"),
], ids=["no-obstacles", "no-delay", "64-robots", "params-formation", "observation-options"])
def test_other_configs_follow_the_single_env(cfg):
    batch = batched_env(2, **cfg)
    obs, _ = batch.reset(seed=3)
    envs = [gt_tracking_env.parallel_env(**cfg) for _ in range(2)]
    for k, env in enumerate(envs):
        env.reset(seed=3 + k)
    rng = np.random.default_rng(0)
    for _ in range(150):
        actions = rng.integers(0, 3, (2, batch.n_robots))
        obs, rewards, terminated, truncated, _ = batch.step(actions)
        for k, env in enumerate(envs):
            o, r, te, tr, _ = env.step({a: int(actions[k, j]) for j, a in enumerate(env.possible_agents)})
            assert terminated[k] == te["robot_0"] and truncated[k] == tr["robot_0"]
            if te["robot_0"] or tr["robot_0"]:
                o, _ = env.reset()
            else:
                assert np.abs(batch.game_states()[k].positions - env.unwrapped.game_state().positions).max() <= 1e-9
            np.testing.assert_allclose(obs[k], stacked(o, env.possible_agents), rtol=0, atol=1e-6)


def test_threads_give_the_same_worlds_bit_for_bit():
    """Two threads (the worlds split in two ranges) against one: same observations, rewards,
    contacts and auto-resets, in a crowded config where pymunk resolves contacts every step;
    and the same periods run in free space (the engine's own flags, whose mix-up would move
    nothing a step reports in most periods)."""
    from gt_tracking_env.batched import MIN_WORLDS_PER_THREAD

    assert 130 // MIN_WORLDS_PER_THREAD >= 2, "the test's worlds should make two ranges"
    cfg = dict(CONFIGS["random-3-crowded"], max_cycles=120)
    runs = []
    for threads in (1, 2):
        batch = batched_env(130, n_threads=threads, **cfg)  # 130 worlds: two uneven ranges of 65
        obs, _ = batch.reset(seed=11)
        rng = np.random.default_rng(0)
        out = [obs]
        for _ in range(300):
            obs, rewards, terminated, truncated, infos = batch.step(rng.integers(0, 3, (130, 3)))
            # every info (I1..I4, contacts by kind, distances, final observations: what each
            # thread writes for its worlds) as well as what the step returns
            out += [obs, rewards, terminated, truncated, *(infos[key] for key in sorted(infos)),
                    batch.game_arrays().positions.copy(), np.array(batch.free_share)]
        assert batch.free_share < 1.0
        runs.append(out)
    contacts = sum(int(infos[f"collisions_{kind}"].sum()) for kind in CONTACT_KINDS)
    assert contacts > 0, "the worlds should meet each other and the obstacles"
    for a, b in zip(*runs):
        assert np.array_equal(a, b)


def _arrays(returned):
    """A step's or reset's arrays, its infos' included, in a fixed order."""
    *arrays, infos = returned
    return arrays + [infos[key] for key in sorted(infos)]


@pytest.mark.parametrize("threads", [1, 2])
def test_what_a_step_returns_is_the_callers(threads):
    """The arrays a step or reset returns are new each time: later steps (with auto-resets)
    leave them as they were, and writing into them changes neither the engine nor later steps.
    130 worlds: with two threads, the parallel step writes them (two ranges of 65)."""
    from gt_tracking_env.batched import MIN_WORLDS_PER_THREAD
    from gt_tracking_env.threads import MAX_THREADS

    if threads > MAX_THREADS:
        pytest.skip("one core")
    assert 130 // MIN_WORLDS_PER_THREAD >= 2, "the test's worlds should make two ranges"
    cfg = dict(CONFIGS["random-3-crowded"], max_cycles=7)
    scribbled, kept = (batched_env(130, n_threads=threads, **cfg) for _ in range(2))
    rng = np.random.default_rng(3)
    scribbled.reset(seed=5)
    held = [_arrays(kept.reset(seed=5))]
    copies = [[a.copy() for a in held[0]]]
    for _ in range(16):  # auto-resets after steps 7 and 14
        actions = rng.integers(0, 3, (130, 3))
        mine, theirs = _arrays(scribbled.step(actions)), _arrays(kept.step(actions))
        for a, b in zip(mine, theirs):
            assert np.array_equal(a, b)
        for a in mine:  # the caller writes into what it got: the engine must not see it
            if a.flags.writeable:
                a[...] = 9
        held.append(theirs)
        copies.append([a.copy() for a in theirs])
    for arrays, at_the_time in zip(held, copies):
        for a, b in zip(arrays, at_the_time):
            assert np.array_equal(a, b)


def test_bad_thread_counts_are_refused():
    from gt_tracking_env.threads import MAX_THREADS

    for bad in (0, MAX_THREADS + 1, 1.5, True):
        with pytest.raises(ValueError, match="n_threads must be"):
            batched_env(2, n_threads=bad)


def test_a_closed_engine_refuses_every_call():
    """close() frees the worlds' pymunk spaces: stepping them afterwards would touch freed memory
    (a segmentation fault once another engine reuses it), so every call is refused by name."""
    other = batched_env(2, scenario="paper")  # another engine alive, as when the crash showed
    other.reset(seed=0)
    batch = batched_env(2, scenario="paper")
    batch.reset(seed=0)
    batch.close()
    batch.close()  # twice is harmless
    calls = {"step()": lambda: batch.step(np.ones((2, 3), dtype=int)), "reset()": lambda: batch.reset(seed=1),
             "advance()": lambda: batch.advance(np.ones((2, 3), dtype=np.int64)), "game_states()": batch.game_states,
             "game_arrays()": batch.game_arrays, "game_state()": lambda: batch.game_state(0),
             "world()": lambda: batch.world(0), "scenario()": lambda: batch.scenario(0), "state()": batch.state,
             "timings()": lambda: batch.timings(np.ones((2, 3), dtype=int), repeats=1),
             "reset_worlds()": lambda: batch.reset_worlds([0])}
    for name, call in calls.items():
        with pytest.raises(RuntimeError, match=rf"{re.escape(name)} called on a closed BatchedEnv"):
            call()
    other.step(np.ones((2, 3), dtype=int))  # the other engine is untouched


def _free_space_check(pos, tgt, obstacles, arena=(-10.0, -10.0, 10.0, 10.0)):
    from gt_tracking_env import _batch_kernels
    from gt_tracking_env.batched import physics_constants
    from gt_tracking_env.params import Params

    return _batch_kernels.no_contact_possible(np.array(pos, dtype=float), np.array(tgt, dtype=float),
                                              np.array(obstacles, dtype=float).reshape(-1, 2),
                                              np.array(arena, dtype=float), physics_constants(Params()))


def test_free_space_check_per_margin():
    """Each pair pymunk collides is free exactly while its gap exceeds what both bodies can travel
    in a period (robot vmax·dt, target vg·dt, plus 1 µm): 10 µm either side of each margin."""
    from gt_tracking_env.params import Params
    from gt_tracking_env.physics import WALL_RADIUS

    p = Params()
    reach = p.vmax * p.dt + 1e-6
    far = [5.0, 5.0]
    margins = {  # the centre distance at which contact becomes possible, and the layout at distance d
        "robot-robot": (2 * p.Dr + 2 * reach, lambda d: ([[0.0, 0.0], [d, 0.0]], far, [])),
        "robot-target": (2 * p.Dr + reach + p.vg * p.dt, lambda d: ([[0.0, 0.0]], [d, 0.0], [])),
        "robot-obstacle": (p.Dr + p.obstacle_radius + reach, lambda d: ([[0.0, 0.0]], far, [[0.0, d]])),
        "robot-wall": (p.Dr + WALL_RADIUS + reach, lambda d: ([[-10.0 + d, 0.0]], far, [])),
    }
    for name, (margin, layout) in margins.items():
        assert _free_space_check(*layout(margin + 1e-5)), f"{name}: free just outside its margin"
        assert not _free_space_check(*layout(margin - 1e-5)), f"{name}: contact possible just inside its margin"


def test_head_on_robots_collide_as_in_the_readable_physics():
    """Two robots behind the target turning toward each other for 3 s, then straight, meet head
    on: the engine's contact counts and positions follow `World` stepping pymunk at every
    substep (the free-space check must hand the periods to pymunk before they touch)."""
    cfg = dict(scenario="random", n_robots=2, n_obstacles=0, obs_obstacles=0, init_noise=0.0,
               formation=[[-0.5, 0.3], [-0.5, -0.3]])
    batch = batched_env(1, **cfg)
    batch.reset(seed=0)
    ref = ReferenceWorld(cfg, 0)
    begun, pymunk_periods = 0, 0
    for t in range(170):
        actions = np.array([[0, 2]]) if t < 30 else np.array([[1, 1]])  # right / left, then straight
        obs, rewards, terminated, truncated, infos = batch.step(actions)
        ref_obs, ref_costs, ref_contacts, ended = ref.step(actions[0])
        mine = np.stack([infos[f"collisions_{kind}"][0] for kind in CONTACT_KINDS], axis=-1)
        np.testing.assert_array_equal(mine, ref_contacts)
        assert np.abs(batch.game_states()[0].positions - ref.world.positions).max() <= 1e-9
        begun += int(ref_contacts[:, 0].sum())
        pymunk_periods += batch.free_share == 0.0
    assert begun > 0 and pymunk_periods > 0, "the robots should have met each other"


def test_finished_is_cleared_by_an_auto_reset():
    """A world whose target reached its route's end restarts in the same step: `finished` then
    describes the new episode (False), while the step's `terminated` reported the end."""
    batch = batched_env(1, scenario="paper")
    batch.reset(seed=0)
    ended = False
    for _ in range(10_000):
        _, _, terminated, truncated, _ = batch.step(np.ones((1, 3), dtype=int))
        if terminated[0]:
            ended = True
            break
    assert ended and not batch.finished[0]


def test_route_corners_follow_the_readable_physics():
    """A world driven by the switching controller through its route's first two corners (seed
    98 of the random scenario has the shortest two first legs, 4.3 m, ~2,540 steps): target,
    robots and observations as `World` and the model give them at every step, including the
    corner periods, where the target follows the polyline within the period."""
    from baselines.batch import BatchPolicy

    cfg = dict(scenario="random", n_robots=3, n_obstacles=0, obs_obstacles=0, init_noise=0.05)
    batch = batched_env(1, **cfg)
    obs, _ = batch.reset(seed=98)
    ref = ReferenceWorld(cfg, 98)
    controller = BatchPolicy("switching", 1)
    corners, heading = 0, batch.game_states()[0].target_heading
    for _ in range(2700):
        actions = controller.act(obs, batch)
        obs, rewards, terminated, truncated, infos = batch.step(actions)
        ref_obs, ref_costs, ref_contacts, ended = ref.step(actions[0])
        assert not ended
        state = batch.game_states()[0]
        np.testing.assert_array_equal(state.target, ref.world.target)
        assert np.abs(state.positions - ref.world.positions).max() <= 1e-9
        np.testing.assert_allclose(obs[0], ref_obs, rtol=0, atol=1e-6)
        np.testing.assert_allclose(-rewards[0], ref_costs, rtol=1e-9)
        corners += state.target_heading != heading
        heading = state.target_heading
    assert corners >= 2, "the target should have passed two corners"


def test_overflowing_cost_weights_are_refused_not_passed_on():
    """K1 = K2 = 1e308 make the realised costs inf: reset (single env and batch) refuses, naming
    the world and the weights, instead of handing out inf rewards."""
    cfg = dict(scenario="paper", params={"K1": 1e308, "K2": 1e308})
    for env in (gt_tracking_env.parallel_env(**cfg), batched_env(3, **cfg)):
        with pytest.raises(ValueError, match=r"world 0: the realised costs .* are not finite; the cost weights K1=1e\+308"):
            env.reset(seed=0)


def test_costs_that_overflow_in_a_step_are_refused_naming_the_world():
    """K1 = 1.15e308 keeps the costs finite at the start (K1·I1 = 1.5e308) but not once a robot
    turns for 160 periods (I1 grows 1.28x): the step that overflows refuses, naming the one world
    whose robots turned (world 2; the others go straight), as the single env's step does."""
    cfg = dict(scenario="paper", init_noise=0.0, params={"K1": 1.15e308})
    batch = batched_env(3, **cfg)
    batch.reset(seed=0)
    actions = np.ones((3, 3), dtype=np.int64)
    actions[2] = 0
    done = 0
    with pytest.raises(ValueError, match=r"world 2: the realised costs .* are not finite; the cost weights K1=1\.15e\+308"):
        for done in range(200):
            batch.step(actions)
    assert done == 160, "the 161st step should overflow (and no earlier one)"
    single = gt_tracking_env.parallel_env(**cfg)
    single.reset(seed=0)
    with pytest.raises(ValueError, match=r"world 0: the realised costs .* are not finite"):
        for _ in range(200):
            single.step({a: 0 for a in single.agents})


def test_a_batch_that_would_not_fit_in_memory_is_refused(monkeypatch):
    from gt_tracking_env import batched

    monkeypatch.setattr(batched, "available_memory_bytes", lambda: 64 * 2**20)  # 64 MiB left
    with pytest.raises(ValueError, match=r"n_worlds=1024 needs about 0\.2 GiB .* 0\.1 GiB is available"):
        batched_env(1024, scenario="random", n_robots=3)
    assert batched_env(64, scenario="random", n_robots=3).n_worlds == 64  # ~12 MiB: fits


def test_gymnasium_vector_conventions():
    """num_envs, single_* spaces per robot, the batch's spaces (B, N, ...) as reset and step
    give and take them, metadata with the same-step autoreset mode, close."""
    batch = gt_tracking_env.batched_env(n_worlds=5, scenario="random", n_robots=3, max_cycles=4)
    single = gt_tracking_env.parallel_env(scenario="random", n_robots=3)
    assert batch.num_envs == 5
    assert batch.single_observation_space == single.observation_space("robot_0")
    assert batch.single_action_space == single.action_space("robot_0")
    assert batch.state_space == batch.single_state_space == single.state_space
    obs, _ = batch.reset(seed=0)
    assert batch.observation_space.shape == obs.shape == (5, 3, batch.single_observation_space.shape[0])
    assert batch.observation_space.contains(obs)
    assert batch.action_space.shape == (5, 3) and (batch.action_space.nvec == 3).all()
    batch.action_space.seed(0)
    ended = []
    for _ in range(6):  # through the auto-reset at max_cycles
        obs, rewards, terminations, truncations, infos = batch.step(batch.action_space.sample())
        assert batch.observation_space.contains(obs) and rewards.shape == (5, 3)
        ended.append(bool(infos["_final_obs"].all()))
    assert ended == [False, False, False, True, False, False]  # all restarted within step 4
    meta = batch.metadata
    assert str(getattr(meta["autoreset_mode"], "value", meta["autoreset_mode"])) == "SameStep"
    assert meta["name"] == single.metadata["name"] and meta["render_modes"] == []
    batch.close()


@pytest.mark.parametrize("config", [dict(scenario="paper"), dict(scenario="random", n_robots=5, n_obstacles=0),
                                    dict(scenario="random", n_robots=2, n_obstacles=3)])
def test_state_from_the_arrays_is_build_state_of_each_world(config):
    """`BatchedEnv.state()` (vectorised) gives bit for bit what `build_state` gives each world's
    GameState — after resets and steps with turns, through auto-resets."""
    from gt_tracking_env.observations import build_state

    batch = gt_tracking_env.batched_env(n_worlds=4, max_cycles=6, init_noise=0.05, **config)
    batch.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(9):
        np.testing.assert_array_equal(batch.state(), np.stack([build_state(s) for s in batch.game_states()]))
        batch.step(rng.integers(0, 3, (4, batch.n_robots)))
    assert batch.state().dtype == np.float32 and batch.state().shape == (4, batch.state_layout.size)


_ONE_SPECIALISATION_PROBE = """
import gc, json, numpy as np
import gt_tracking_env
from numba.core.registry import CPUDispatcher
from baselines.policies import make_policy
env = gt_tracking_env.TargetTrackingEnv()
obs, _ = env.reset(seed=0)
for name in ("nash", "stackelberg", "switching", "team_optimum"):
    policy = make_policy(name)
    for _ in range(3):
        obs, *_ = env.step(policy.act(obs, env))
rng = np.random.default_rng(0)
assert 128 // gt_tracking_env.batched.MIN_WORLDS_PER_THREAD >= 2  # the parallel step runs
for b, threads in ((1, 1), (128, 2)):  # one thread and numba's parallel ranges, contacts, auto-resets
    batch = gt_tracking_env.batched_env(b, n_threads=threads, scenario="random", n_obstacles=12, formation=0.2,
                                        max_cycles=6)
    batch.reset(seed=0)
    for _ in range(12):
        batch.step(rng.integers(0, 3, (b, 3)))
print(json.dumps({f"{d.py_func.__module__}.{d.__name__}": [str(s) for s in d.overloads]
                  for d in gc.get_objects() if isinstance(d, CPUDispatcher) and len(d.overloads) > 1}))
"""

#: kernels that take their arrays both from a read-only `GameState` and from the engine's own
#: (writable) arrays: numba compiles one specialisation for each
_TWO_SPECIALISATIONS = {"gt_tracking_env._kernels.nearest_static"}


def test_each_kernel_compiles_for_one_set_of_types():
    """A single env's episode with each controller's decisions, and batched steps (one and two
    threads, contacts, auto-resets) compile each kernel once: a second specialisation (a
    literal argument, a read-only array where another caller passes a writable one) costs
    seconds of a cold start for the same machine code. (The compiled batched controllers are
    left out: with numba 0.60, the floor, they pass some arrays writable where the per-world
    policies pass them read-only, so a process using both compiles five decision kernels
    twice; numba 0.68 types them alike.)"""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _ONE_SPECIALISATION_PROBE], capture_output=True, text=True,
                         check=True, timeout=600)
    repeated = json.loads(out.stdout.strip().splitlines()[-1])
    assert set(repeated) <= _TWO_SPECIALISATIONS, repeated


def test_the_compile_notice_reads_numbas_cache_as_numba_does(tmp_path, monkeypatch):
    """`is_cached` says what numba then does — load the kernel from its cache (a cache hit) or
    compile it: before the first compilation, after it, once the source file's time is renewed
    with the same contents (a checkout: numba 0.68 stamps its index with the contents and loads
    it; 0.60, the floor, stamps the time and size and compiles again), and once the contents
    change."""
    import importlib
    import os

    source = tmp_path / "tiny_kernel.py"
    source.write_text("from numba import njit\n\n@njit(cache=True)\ndef twice(x):\n    return 2 * x\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    from gt_tracking_env.compile_notice import is_cached

    def fresh():
        import sys

        sys.modules.pop("tiny_kernel", None)
        return importlib.import_module("tiny_kernel").twice

    def notice_then_numba():
        kernel = fresh()
        said = is_cached(kernel)
        assert kernel(2) in (4, 6)
        return said, sum(kernel.stats.cache_hits.values()) > 0

    assert notice_then_numba() == (False, False)  # nothing cached: compiled
    assert notice_then_numba() == (True, True)  # cached: loaded
    later = source.stat().st_mtime + 100
    os.utime(source, (later, later))
    said, loaded = notice_then_numba()
    assert said == loaded
    source.write_text(source.read_text().replace("2 * x", "3 * x"))
    assert notice_then_numba() == (False, False)


def test_the_game_arrays_kept_for_a_state_are_renewed_whenever_the_state_changes():
    """`game_arrays()` is built once per state (an evaluation reads it three times a step):
    after a step, an auto-reset, `reset`, `reset_worlds` and `restore` it equals the arrays
    of a fresh engine brought to the same state (the route heading is a copy, not a view)."""
    def same(a, b):
        return all(np.array_equal(x, y) for x, y in zip(a, b))

    config = dict(scenario="random", n_obstacles=2, max_cycles=3)
    batch = gt_tracking_env.batched_env(3, **config)
    batch.reset(seed=5)
    first = batch.game_arrays()
    assert batch.game_arrays() is first  # kept
    other = gt_tracking_env.batched_env(3, **config)
    other.reset(seed=9)
    batch.reset(seed=9)  # another scenario in every world: another route heading
    assert same(batch.game_arrays(), other.game_arrays())
    assert not np.array_equal(first.route_heading, batch.game_arrays().route_heading)
    turns = np.ones((3, batch.n_robots), dtype=np.int64)
    for _ in range(3):  # the third step ends every episode: auto-resets
        batch.game_arrays()
        batch.step(turns)
        other.step(turns)
        assert same(batch.game_arrays(), other.game_arrays())
    snap = batch.snapshot(1)
    batch.game_arrays()
    batch.reset_worlds([1])
    other.reset_worlds([1])
    assert same(batch.game_arrays(), other.game_arrays())
    batch.game_arrays()
    batch.restore(snap, 1)
    other.restore(snap, 1)
    assert same(batch.game_arrays(), other.game_arrays())
