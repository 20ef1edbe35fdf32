"""The compiled batched controllers (`baselines._batch_kernels`, `BatchPolicy`) against the
per-world policies and the rules of `baselines.equilibria`: same joint actions, same reports."""

import numpy as np
import pytest

from baselines import _batch_kernels, equilibria
from baselines.batch import BatchPolicy
from baselines.policies import make_policy
from gt_tracking_env import batched_env

CONFIGS = {
    "paper-3": dict(scenario="paper", init_noise=0.05),
    # slots 0.35 m apart around the target: robots bump into each other and the target
    "crowded-3": dict(scenario="random", n_robots=3, n_obstacles=12, init_noise=0.05, formation=0.2),
    "random-5": dict(scenario="random", n_robots=5, init_noise=0.05),
}
RULES = ["nash", "stackelberg", "switching", "team_optimum", "stackelberg(leader_from=realised)",
         "switching(follower_ties=eq23,threshold=7.5)"]


def _drive(name, cfg, steps, n_worlds=3, seed=1, shake_every=5, n_threads=None):
    """Runs a BatchPolicy and one per-world policy (reading the same worlds) side by side; every
    `shake_every` steps random actions are played instead, so the robots meet obstacles and
    each other. Yields (step, compiled actions, compiled infos, reference actions, reference infos)."""
    batch = batched_env(n_worlds, **cfg)
    obs, _ = batch.reset(seed=seed)
    compiled = BatchPolicy(name, n_worlds, n_threads=n_threads)
    compiled.reset(seed=seed)
    assert compiled.rule is not None, "this policy should run the compiled kernel"
    references = [make_policy(name) for _ in range(n_worlds)]
    rng = np.random.default_rng(seed)
    contacts = 0
    for t in range(steps):
        actions = compiled.act(obs, batch)
        expected = []
        for k, policy in enumerate(references):
            joint = policy.act({}, batch.world(k))
            expected.append([joint[a] for a in batch.possible_agents])
        yield t, actions, compiled, np.array(expected), references
        played = rng.integers(0, 3, actions.shape) if t % shake_every == shake_every - 1 else actions
        obs, _, _, _, infos = batch.step(played)
        contacts += sum(int(infos[f"collisions_{k}"].sum()) for k in ("robot", "target", "obstacle", "wall"))
    _drive.contacts = contacts


@pytest.mark.parametrize("name", ["switching", "team_optimum", "nash(method=best_response)"])
def test_info_arrays_read_what_the_info_dicts_say(name):
    """`BatchPolicy.info_arrays()` (read from the compiled decisions' arrays) against
    `InfoArrays.of` the info dicts, with only some worlds decided at a step and a world reset
    (its info then empty) — switching plays Stackelberg steps (messages) in the crowded config."""
    from baselines.batch import InfoArrays

    batch = batched_env(4, **CONFIGS["crowded-3"])
    obs, _ = batch.reset(seed=2)
    policy = BatchPolicy(name, 4)
    policy.reset(seed=2)
    stackelberg = 0
    for t in range(60):
        worlds = [0, 1, 2, 3] if t % 3 else [1, 3]
        actions = policy.act(obs, batch, worlds=worlds)
        if t == 30:
            policy.reset(worlds=[2])
        mine, theirs = policy.info_arrays(), InfoArrays.of(list(policy.infos))
        for field in InfoArrays._fields:
            assert np.array_equal(getattr(mine, field), getattr(theirs, field)), (t, field)
        stackelberg += int(mine.stackelberg.sum())
        obs, *_ = batch.step(actions)
    assert name != "switching" or stackelberg > 0, "switching should play some Stackelberg steps here"


@pytest.mark.parametrize("name", RULES)
@pytest.mark.parametrize("cfg", list(CONFIGS), ids=list(CONFIGS))
def test_compiled_decisions_equal_the_per_world_policies(name, cfg):
    for t, actions, compiled, expected, references in _drive(name, CONFIGS[cfg], 200):
        assert np.array_equal(actions, expected), (t, actions, expected)
        for k, policy in enumerate(references):
            mine = dict(compiled.infos[k])
            theirs = dict(policy.info)
            mine.pop("decision_time"), theirs.pop("decision_time")
            assert mine == theirs, (t, k)
    for k, policy in enumerate(references):
        assert compiled.steps[k] == policy.steps
        assert compiled.stackelberg_steps[k] == policy.stackelberg_steps
        assert compiled.messages[k] == policy.messages
    if cfg == "crowded-3":
        assert _drive.contacts > 0, "the crowded episodes should have contacts"


SEARCH_CONFIGS = {
    "random-9": dict(scenario="random", n_robots=9, init_noise=0.05),
    "crowded-12": dict(scenario="random", n_robots=12, n_obstacles=6, init_noise=0.05, formation=0.45),
}


@pytest.mark.parametrize("name", RULES + ["nash(method=best_response)"])
@pytest.mark.parametrize("cfg", list(SEARCH_CONFIGS), ids=list(SEARCH_CONFIGS))
def test_searched_decisions_equal_the_per_world_policies(name, cfg):
    """Above N = 8 (or with method=best_response) the compiled search, each world starting from
    its previous decision, against the per-world policies' search."""
    methods = set()
    for t, actions, compiled, expected, references in _drive(name, SEARCH_CONFIGS[cfg], 60):
        assert np.array_equal(actions, expected), (t, actions, expected)
        for k, policy in enumerate(references):
            mine, theirs = dict(compiled.infos[k]), dict(policy.info)
            mine.pop("decision_time"), theirs.pop("decision_time")
            assert mine == theirs, (t, k)
            methods.add(mine["method"])
    assert methods == {"best_response"}


def test_compiled_decisions_do_not_depend_on_the_thread_count():
    """70 worlds: two threads decide two ranges (`compiled_threads`: at least
    `MIN_DECISIONS_PER_THREAD` worlds a thread), each with its own scratch arrays."""
    from baselines.batch import compiled_threads
    from gt_tracking_env.threads import MAX_THREADS

    if MAX_THREADS < 2:
        pytest.skip("one core")
    assert compiled_threads(70, 2) == 2
    runs = []
    for threads in (1, 2):
        batch = batched_env(70, **CONFIGS["crowded-3"])
        obs, _ = batch.reset(seed=0)
        policy = BatchPolicy("switching", 70, n_threads=threads)
        out = []
        for _ in range(40):
            actions = policy.act(obs, batch)
            out.append((actions.copy(), policy.decisions.costs.copy(), policy.decisions.regret.copy()))
            obs, *_ = batch.step(actions)
        runs.append(out)
    for (a1, c1, r1), (a2, c2, r2) in zip(*runs):
        assert np.array_equal(a1, a2) and np.array_equal(c1, c2) and np.array_equal(r1, r2)


def test_only_the_chosen_worlds_are_decided():
    batch = batched_env(4, **CONFIGS["paper-3"])
    obs, _ = batch.reset(seed=0)
    policy = BatchPolicy("nash", 4)
    mask = np.array([True, False, True, False])
    actions = policy.act(obs, batch, worlds=mask)
    full = BatchPolicy("nash", 4).act(obs, batch)
    assert np.array_equal(actions[[0, 2]], full[[0, 2]]) and (actions[[1, 3]] == 1).all()
    assert policy.infos[1] == {} and policy.infos[0]["mode"] == "nash"
    assert policy.steps.tolist() == [1, 0, 1, 0]
    assert np.array_equal(policy.act(obs, batch, worlds=[2, 0]), actions)


def test_worlds_given_in_any_int64_layout_reach_the_kernel_as_its_one_type():
    """Sorted int64 indices pass straight through (an evaluation's live worlds, every step); a
    read-only, strided or unsorted array is copied first: the same decisions, and the kernel
    compiles no second specialisation for it."""
    from baselines import _batch_kernels

    batch = batched_env(6, **CONFIGS["paper-3"])
    obs, _ = batch.reset(seed=0)
    want = BatchPolicy("switching", 6).act(obs, batch, worlds=[1, 3, 4])
    kernels = [_batch_kernels.decide_worlds]
    before = [len(k.signatures) for k in kernels]
    read_only = np.array([1, 3, 4], dtype=np.int64)
    read_only.flags.writeable = False
    strided = np.array([1, 0, 3, 0, 4], dtype=np.int64)[::2]
    for worlds in (read_only, strided, np.array([4, 1, 3]), np.array([1, 3, 4], dtype=np.int64)):
        assert np.array_equal(BatchPolicy("switching", 6).act(obs, batch, worlds=worlds), want)
    assert [len(k.signatures) for k in kernels] == before


def test_decided_compiled_names_the_compiled_rules_and_loads_nothing():
    from baselines.batch import decided_compiled

    assert all(decided_compiled(n) for n in ("nash", "stackelberg", "switching(threshold=8)", "team_optimum"))
    assert not any(decided_compiled(n) for n in ("random", "straight", "rollout(horizon=2)", "actor:no/such/file.pt",
                                                 "ppo:no/such/file.zip", "my_module:greedy"))


@pytest.mark.parametrize("worlds, message", [
    ([1.7], "worlds must be world indices"),
    ([-1], "worlds must be indices in 0..3, got -1"),
    ([4], "worlds must be indices in 0..3, got 4"),
    (np.array([True, False]), r"worlds as a mask must have shape \(4,\)"),
    ([[0, 1]], "worlds must be world indices"),
])
def test_bad_worlds_are_refused(worlds, message):
    batch = batched_env(4, **CONFIGS["paper-3"])
    obs, _ = batch.reset(seed=0)
    for name in ("switching", "random"):
        with pytest.raises(ValueError, match=message):
            BatchPolicy(name, 4).act(obs, batch, worlds=worlds)


@pytest.mark.parametrize("n_robots", [3, 9])
def test_non_finite_costs_name_the_world(n_robots):
    """A NaN in a world's state (injected: the env refuses non-finite costs itself) makes the
    compiled decision refuse, naming the world, exhaustive and searched alike."""
    batch = batched_env(2, scenario="random", n_robots=n_robots)
    obs, _ = batch.reset(seed=0)
    arrays = batch.game_arrays()
    positions = arrays.positions.copy()
    positions[1, 0, 0] = np.nan
    batch.game_arrays = lambda: arrays._replace(positions=positions)
    with pytest.raises(ValueError, match="world 1: cost tensor contains non-finite values"):
        BatchPolicy("switching", 2).act(obs, batch)


def test_a_reset_world_searches_afresh_like_a_reset_policy():
    """After `reset(worlds=[0])` world 0's search has no previous decision (as `GamePolicy.reset`
    leaves it), world 1's keeps its own."""
    cfg = SEARCH_CONFIGS["random-9"]
    batch = batched_env(2, **cfg)
    obs, _ = batch.reset(seed=0)
    compiled = BatchPolicy("switching", 2)
    references = [make_policy("switching") for _ in range(2)]
    for t in range(30):
        if t == 15:
            compiled.reset(worlds=[0])
            references[0].reset()
        actions = compiled.act(obs, batch)
        for k, policy in enumerate(references):
            joint = policy.act({}, batch.world(k))
            assert actions[k].tolist() == [joint[a] for a in batch.possible_agents]
            assert compiled.infos[k]["sweeps"] == policy.info["sweeps"], (t, k)
        obs, *_ = batch.step(actions)
    assert compiled.steps.tolist() == [15, 30]


def test_a_subclass_of_a_controller_is_decided_by_its_own_code():
    from baselines.policies import NashPolicy

    class Cautious(NashPolicy):
        name = "cautious"

        def decide(self, costs, env):
            decision = super().decide(costs, env)
            return decision.__class__(**{**decision.__dict__, "profile": (1,) * len(decision.profile)})

    batch = batched_env(2, **CONFIGS["paper-3"])
    obs, _ = batch.reset(seed=0)
    policy = BatchPolicy(Cautious, 2)
    assert policy.rule is None and (policy.act(obs, batch) == 1).all()


# --- the rules on crafted games: ties, several equilibria, no pure equilibrium -------------


def _games(n, count, seed, levels):
    """Cost tensors (N, 3, ..., 3) of small integers: many exact ties and several equilibria."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield rng.integers(0, levels, size=(n,) + (3,) * n).astype(float)


def _flat_decision(c, rule, threshold=-np.inf, leader=-1, leader_ties=True):
    flat, mode, lead, rho, eps, i_max, status = _batch_kernels.decide_flat(
        np.ascontiguousarray(c.reshape(c.shape[0], -1)), rule, threshold, leader, leader_ties)
    assert status == _batch_kernels.OK
    profile = np.unravel_index(flat, c.shape[1:])
    return tuple(int(x) for x in profile), _batch_kernels.MODES[mode], lead, rho, eps, i_max


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_decide_flat_equals_the_rules_on_games_with_ties(n):
    seen = {"several": 0, "none": 0, "stackelberg_ties": 0}
    for c in _games(n, 300, seed=n, levels=3):
        nash = equilibria.nash_details(c)
        seen["several"] += len(nash.equilibria) > 1 and nash.pure
        seen["none"] += not nash.pure
        got = _flat_decision(c, 0)
        assert got[0] == nash.profile and got[3] == nash.regret and got[4] == nash.epsilon and got[5] == nash.i_max
        for ties in ("leader", "eq23"):
            for threshold in (-np.inf, nash.i_max, np.nextafter(nash.i_max, np.inf)):
                want = equilibria.switching_details(c, threshold, ties=ties)
                got = _flat_decision(c, 2, threshold, leader_ties=ties == "leader")
                assert got[:3] == (want.profile, want.mode, -1 if want.leader is None else want.leader)
                assert got[3] == want.regret and got[4] == want.epsilon and got[5] == want.i_max
            for leader in range(n):
                want = equilibria.stackelberg_details(c, leader, ties)
                got = _flat_decision(c, 1, leader=leader, leader_ties=ties == "leader")
                assert got[0] == want.profile and got[2] == leader and got[3] == want.regret
                assert got[4] == want.epsilon
                seen["stackelberg_ties"] += len(want.equilibria) > 1
        team = equilibria.team_optimum_details(c)
        got = _flat_decision(c, 3)
        assert got[0] == team.profile and got[3] == team.regret
    if n >= 2:  # the games reach what random env states do not
        assert seen["several"] > 10 and seen["stackelberg_ties"] > 10
    if n == 3:  # some of these games have no pure equilibrium (the fallback's ε)
        assert seen["none"] > 0


def test_decide_flat_falls_back_to_least_regret_without_a_pure_equilibrium():
    """Rock-paper-scissors as costs: no pure equilibrium; every profile has regret 1 or 2."""
    beats = np.array([[0, 1, -1], [-1, 0, 1], [1, -1, 0]], dtype=float)  # row's cost against column
    c = np.stack([beats, beats.T])
    nash = equilibria.nash_details(c)
    assert not nash.pure
    got = _flat_decision(c, 0)
    assert got[0] == nash.profile and got[4] == nash.epsilon > 0


def test_decide_flat_team_optimum_ties_go_to_the_smallest_profile():
    c = np.zeros((2, 3, 3))
    c[:, 0, 0] = 5.0  # every other profile totals 0: the first of those is (0, 1)
    assert _flat_decision(c, 3)[0] == (0, 1)
    tol = 1e-12 * 5.0  # 1e-12·max(1, max |C|)
    c[:, 0, 1] = 0.6 * tol  # a total of 1.2·tol: beyond tol, within N·tol of the least, still a tie
    assert _flat_decision(c, 3)[0] == (0, 1)
    c[:, 0, 1] = 1.1 * tol  # a total of 2.2·tol, beyond N·tol: the next profile, (0, 2) at 0
    assert _flat_decision(c, 3)[0] == (0, 2)


def test_decide_flat_refuses_non_finite_costs():
    for bad in (np.nan, np.inf, -np.inf):
        c = np.ones((2, 9))
        c[1, 4] = bad
        assert _batch_kernels.decide_flat(c, 2, 7.96, -1, True)[-1] == _batch_kernels.NOT_FINITE



def test_compiled_search_starts_equal_the_definition_with_tied_actions():
    """A robot whose three predicted positions coincide (zero commanded speed) has three equal
    costs: its individually best start is its lowest action, in both forms; with a leader fixed
    and a previous decision the rows are the same distinct rows in the same order."""
    from baselines._kernels import single_cost_parts
    from gt_tracking_env import model, parallel_env

    env = parallel_env(scenario="random", n_robots=9, init_noise=0.05)
    env.reset(seed=3)
    game = model.predicted_game(env.unwrapped.game_state())
    predicted = game.predicted.copy()
    predicted[2, :, :] = predicted[2, 1, :]  # robot 2 stands still whatever it chooses
    game = game._replace(predicted=predicted)
    parts = single_cost_parts(predicted, game.obstacles, game.predicted_target, game.slots, game.gaps)
    previous = np.array([0, 2, 1, 1, 0, 2, 2, 1, 0])
    cases = [(None, None, None), (previous, None, None), (previous, (4, 2), np.ones(9, dtype=np.int64)),
             (None, (0, 0), previous)]
    for prev, fixed, first in cases:
        want = equilibria.search_starts(game, None if fixed is None else {fixed[0]: fixed[1]}, prev, first)
        got = _batch_kernels.search_starts(
            predicted, game.obstacles, game.predicted_target, game.slots, game.iref3, game.weights, game.gaps,
            -1 if fixed is None else fixed[0], 0 if fixed is None else fixed[1],
            np.ones(9, dtype=np.int64) if prev is None else prev, prev is not None,
            np.ones(9, dtype=np.int64) if first is None else first, first is not None, *parts)
        assert np.array_equal(got, want), (prev, fixed, first)
    assert equilibria.search_starts(game)[-1][2] == 0  # the tie went to action 0


@pytest.mark.parametrize("still", [(2,), (0, 5), (1, 3, 7)])
def test_compiled_searches_equal_the_definitions_with_tied_actions(still):
    """Robots that stand still whatever they choose (their predicted positions coincide) tie
    exactly: for a still leader every leader action gives the same cost, and the searched
    Stackelberg keeps the first (d_L = 0); the compiled searches agree with
    `equilibria`'s on every reading."""
    from gt_tracking_env import model, parallel_env

    env = parallel_env(scenario="random", n_robots=9, init_noise=0.05)
    env.reset(seed=5)
    game = model.predicted_game(env.unwrapped.game_state())
    predicted = game.predicted.copy()
    for i in still:
        predicted[i, :, :] = predicted[i, 1, :]
    game = game._replace(predicted=predicted)
    args = (predicted, *game[1:])
    for previous in (None, np.array([2, 0, 1, 1, 2, 0, 0, 1, 2])):
        prev = np.ones(9, dtype=np.int64) if previous is None else previous
        nash = equilibria.nash_search_details(game, previous)
        got = _batch_kernels.nash_searched(*args, prev, previous is not None, equilibria.MAX_SWEEPS)
        assert tuple(got[0]) == nash.profile and np.array_equal(got[1], nash.costs)
        assert (got[2], got[3], got[4]) == (nash.epsilon, nash.regret, nash.sweeps)
        for leader in (still[0], 4):
            for ties in equilibria.FOLLOWER_TIES:
                want = equilibria.stackelberg_search_details(game, leader, ties, nash, previous)
                assert want.profile == tuple(_batch_kernels.stackelberg_searched(
                    *args, leader, ties == "leader", np.array(nash.profile), prev, previous is not None,
                    equilibria.MAX_SWEEPS)[0])
                got = _batch_kernels.stackelberg_searched(*args, leader, ties == "leader",
                                                          np.array(nash.profile), prev, previous is not None,
                                                          equilibria.MAX_SWEEPS)
                assert tuple(got[0]) == want.profile and np.array_equal(got[1], want.costs), (leader, ties)
                assert (got[2], got[3], got[4]) == (want.epsilon, want.regret, want.sweeps)
                if leader == still[0]:
                    assert want.profile[leader] == 0  # equal leader costs: the first leader action
        team = equilibria.team_optimum_search_details(game, previous)
        got = _batch_kernels.team_optimum_searched(*args, prev, previous is not None, equilibria.MAX_SWEEPS)
        assert tuple(got[0]) == team.profile and (got[2], got[3], got[4]) == (team.pure, team.regret, team.sweeps)


def test_cached_single_costs_equal_the_models_costs_bit_for_bit():
    """The search's cached cost parts (`single_cost_parts`) give exactly `model`'s deviation and
    profile costs, also with obstacles nearer the robots than the target is (random layouts)."""
    from baselines import _kernels as bk
    from gt_tracking_env import _kernels as mk
    from gt_tracking_env import model, parallel_env

    env = parallel_env(scenario="random", n_robots=9, init_noise=0.05)
    env.reset(seed=1)
    game = model.predicted_game(env.unwrapped.game_state())
    rng = np.random.default_rng(0)
    nearer = 0
    for trial in range(40):
        obstacles = game.predicted[rng.integers(0, 9, 6), 1] + rng.normal(0, 0.15, (6, 2))  # beside some robots
        gaps = np.array([0.18, 0.18, 0.24]) if trial % 2 else np.zeros(3)
        g = game._replace(obstacles=obstacles, gaps=gaps)
        parts = bk.single_cost_parts(g.predicted, g.obstacles, g.predicted_target, g.slots, g.gaps)
        profile = rng.integers(0, 3, 9)
        want = mk.deviation_costs(g.predicted, profile, *g[1:])
        got = bk.deviation_costs_using(g.predicted, profile, g.predicted_target, g.iref3, g.weights, g.gaps, *parts)
        assert np.array_equal(got, want)
        want = mk.profile_costs(g.predicted, profile, *g[1:])
        got = bk.profile_costs_using(g.predicted, profile, g.predicted_target, g.iref3, g.weights, g.gaps, *parts)
        assert np.array_equal(got, want)
        to_target = np.hypot(*(g.predicted[:, 1] - g.predicted_target).T)
        to_obstacle = np.hypot(*(g.predicted[:, None, 1] - obstacles[None]).transpose(2, 0, 1)).min(axis=1)
        nearer += int((to_obstacle < to_target).sum())
    assert nearer > 40, "the layouts should put obstacles nearer than the target"


def _made_up_games(count, n=4, seed=0):
    """Random geometries (predicted positions, obstacles, slots, weights): unlike env states, they
    cycle under best responses and hold several equilibria. Every third game gives one robot the
    same place for actions 0 and 2 (exact ties between two actions other than the current)."""
    from gt_tracking_env import _kernels as mk
    from gt_tracking_env.model import PredictedGame

    rng = np.random.default_rng(seed)
    for k in range(count):
        predicted = rng.uniform(-0.6, 0.6, (n, 3, 2))
        if k % 3 == 0:
            predicted[k % n, 2] = predicted[k % n, 0]
        game = PredictedGame(predicted, rng.uniform(-1, 1, (2, 2)), np.zeros(2), rng.uniform(-0.8, 0.8, (n, 2)),
                             rng.uniform(0, 0.5, n), rng.uniform(0.1, 2, (n, 4)), np.zeros(3))
        costs = mk.joint_costs(*game).reshape((n,) + (3,) * n)
        yield game, costs, rng


def test_compiled_best_responses_equal_the_definition_on_made_up_games():
    """The compiled dynamics (`_kernels.best_response_path`) walk the path of
    `equilibria.best_response_reference` on the cost tensor, cycles and ties included."""
    from baselines import _kernels as bk

    statuses = {0: 0, 1: 0, 2: 0}
    for game, costs, rng in _made_up_games(400):
        n = costs.shape[0]
        for _ in range(3):
            start = rng.integers(0, 3, n)
            movers = np.ones(n, dtype=np.bool_) if rng.random() < 0.7 else rng.random(n) < 0.7
            players = [i for i in range(n) if movers[i]]
            path, status, _, _ = bk.best_response_path(game.predicted, movers, start, *game[1:], 12,
                                                       np.empty((0, n), dtype=np.int64))
            want_path, want_status = equilibria.best_response_reference(costs, tuple(start), players, 12)
            assert [tuple(p) for p in path] == want_path
            assert equilibria.SEARCH_STATUS[status] == want_status
            statuses[status] += 1
    assert statuses[1] > 10, "made-up games should cycle"


def test_compiled_nash_search_equals_its_definition_on_games_with_several_equilibria():
    """`nash_searched` against `equilibria.nash_search_reference` from the same starts: Eq. 23
    among the equilibria found, which differs from the least summed cost in some games."""
    from baselines._kernels import single_cost_parts

    several = eq23_matters = 0
    for game, costs, rng in _made_up_games(300, seed=1):
        n = costs.shape[0]
        parts = single_cost_parts(game.predicted, game.obstacles, game.predicted_target, game.slots, game.gaps)
        previous = rng.integers(0, 3, n)
        starts = _batch_kernels.search_starts(*game[:], -1, 0, previous, True, previous, False, *parts)
        found, decision, eps = equilibria.nash_search_reference(costs, [tuple(s) for s in starts])
        got = _batch_kernels.nash_searched(*game[:], previous, True, equilibria.MAX_SWEEPS)
        assert tuple(got[0]) == decision and got[2] == eps
        readable = equilibria.nash_search_details(game, previous)  # the per-world policies' form
        assert readable.profile == decision and readable.epsilon == eps
        if len(found) > 1:
            several += 1
            sums = [costs[(slice(None),) + d].sum() for d in found]
            eq23_matters += found[int(np.argmin(sums))] != decision
    assert several > 20 and eq23_matters > 0
