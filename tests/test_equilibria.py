"""Equilibria: vectorised code against brute force, classic games, and properties."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from baselines import equilibria as eq


# --- the fast rules against their brute-force definitions (baselines.equilibria.*_reference) -----


def random_game(rng, n, integer=False):
    shape = (n,) + (3,) * n
    return rng.integers(0, 4, size=shape).astype(float) if integer else rng.normal(size=shape)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("integer", [False, True])
def test_vectorised_equals_brute_force(n, integer):
    rng = np.random.default_rng(100 * n + integer)
    for _ in range(12 if n < 5 else 4):
        c = random_game(rng, n, integer)
        pure, nash = eq.nash_reference(c)
        assert eq.pure_nash_equilibria(c) == pure
        assert eq.nash_decision(c) == nash
        for d in eq.all_profiles(c)[:20]:
            assert eq.regrets(c)[d] == pytest.approx(eq.regret_reference(c, d), abs=1e-12)
        for leader in range(n):
            assert eq.stackelberg_decision(c, leader) == eq.stackelberg_reference(c, leader)
            assert eq.stackelberg_decision(c, leader, "eq23") == eq.stackelberg_reference(c, leader, "eq23")
        assert eq.team_optimum_details(c).profile == eq.team_optimum_reference(c)
        for threshold in (-np.inf, 0.0, 1.0, np.inf):
            fast = eq.switching_details(c, threshold)
            assert (fast.mode, fast.profile) == eq.switching_reference(c, threshold)


def cost_game(*player_matrices):
    """Cost tensor of a 2-player game from each player's cost matrix [d1, d2]."""
    return np.stack([np.asarray(m, float) for m in player_matrices])


def test_prisoners_dilemma_single_equilibrium():
    # actions: 0 = cooperate, 1 = defect; costs are years in prison
    p1 = [[1, 3], [0, 2]]
    c = cost_game(p1, np.transpose(p1))
    assert eq.pure_nash_equilibria(c) == [(1, 1)]
    d = eq.nash_details(c)
    assert d.profile == (1, 1) and d.pure and d.epsilon == 0.0
    assert eq.team_optimum_details(c).profile == (0, 0)


def test_coordination_game_selection_decides():
    # both (0,0) and (1,1) are equilibria; (1,1) is cheaper and more even
    p1 = [[2, 5], [5, 1]]
    p2 = [[2, 5], [5, 1]]
    c = cost_game(p1, p2)
    assert eq.pure_nash_equilibria(c) == [(0, 0), (1, 1)]
    assert eq.nash_decision(c) == (1, 1)
    # exact ties in Eq. 23 → lexicographically smallest profile
    tie = cost_game([[1, 5], [5, 1]], [[1, 5], [5, 1]])
    assert eq.nash_decision(tie) == (0, 0)


def test_matching_pennies_fallback_reports_epsilon():
    p1 = [[0, 1], [1, 0]]
    p2 = [[1, 0], [0, 1]]
    c = cost_game(p1, p2)
    assert eq.pure_nash_equilibria(c) == []
    d = eq.nash_details(c)
    assert not d.pure and d.epsilon == pytest.approx(1.0)
    assert d.equilibria == [(0, 0), (0, 1), (1, 0), (1, 1)]  # all have regret 1


def test_switching_rule_and_leader():
    rng = np.random.default_rng(0)
    c = random_game(rng, 3) + 5
    nash = eq.nash_details(c)
    below = eq.switching_details(c, nash.i_max + 1e-9)
    assert below.mode == "nash" and below.profile == nash.profile
    at = eq.switching_details(c, nash.i_max)
    leader = int(np.argmax(nash.costs))
    assert at.mode == "stackelberg" and at.leader == leader
    assert at.profile == eq.stackelberg_decision(c, leader)
    assert eq.always_stackelberg_details(c).profile == at.profile


@pytest.mark.parametrize(
    "bad,match",
    [
        (np.zeros((2, 3)), r"3 dimensions.*\(2, 3\)"),
        (np.zeros((3, 3, 3)), r"4 dimensions"),
        (np.zeros(3), r"shape"),
        (np.full((1, 3), np.nan), r"non-finite"),
        (np.full((2, 3, 3), np.inf), r"non-finite"),
        (np.zeros((11,) + (1,) * 11), r"N=11.*at most 10"),
    ],
)
def test_bad_cost_tensors(bad, match):
    with pytest.raises(ValueError, match=match):
        eq.nash_decision(bad)


def test_bad_leader():
    with pytest.raises(ValueError, match=r"leader.*\[0, 1\].*5"):
        eq.stackelberg_decision(np.zeros((2, 3, 3)), 5)


def test_reference_rules_on_a_classic_game():
    p1 = [[1, 3], [0, 2]]  # prisoner's dilemma
    c = cost_game(p1, np.transpose(p1))
    assert eq.nash_reference(c) == ([(1, 1)], (1, 1))
    assert eq.regret_reference(c, (0, 0)) == 1.0
    assert eq.selection_score_reference(c, (0, 0)) == 2.0


games = st.integers(1, 4).flatmap(
    lambda n: st.tuples(
        st.just(n),
        st.lists(st.integers(0, 6), min_size=n * 3**n, max_size=n * 3**n),
    )
)


@settings(max_examples=150, deadline=None)
@given(games, st.data())
def test_eq22_stackelberg_leader_no_worse_than_nash(game, data):
    n, values = game
    c = np.array(values, float).reshape((n,) + (3,) * n)
    leader = data.draw(st.integers(0, n - 1))
    if eq.pure_nash_equilibria(c):
        nash = eq.nash_decision(c)
        stack = eq.stackelberg_decision(c, leader)
        assert c[(leader,) + stack] <= c[(leader,) + nash] + 1e-12


@settings(max_examples=150, deadline=None)
@given(games)
def test_nash_profiles_have_zero_regret(game):
    n, values = game
    c = np.array(values, float).reshape((n,) + (3,) * n)
    rho = eq.regrets(c)
    for d in eq.pure_nash_equilibria(c):
        assert rho[d] == 0.0
    d = eq.nash_details(c)
    if d.pure:
        assert rho[d.profile] == 0.0
    else:
        assert rho[d.profile] == pytest.approx(rho.min()) and d.epsilon == pytest.approx(rho.min())


@settings(max_examples=100, deadline=None)
@given(games, st.floats(-5, 15))
def test_switching_is_nash_below_and_stackelberg_at_or_above(game, threshold):
    n, values = game
    c = np.array(values, float).reshape((n,) + (3,) * n)
    nash = eq.nash_details(c)
    sw = eq.switching_details(c, threshold)
    if nash.i_max < threshold:
        assert sw.profile == nash.profile and sw.mode == "nash"
    else:
        assert sw.mode == "stackelberg"
        assert sw.profile == eq.stackelberg_decision(c, int(np.argmax(nash.costs)))


@pytest.mark.parametrize("players", [[3], [-1], [0.5], [True], "01", 2])
def test_bad_players_are_refused_before_compiled_code(players):
    c = random_game(np.random.default_rng(0), 3)
    with pytest.raises(ValueError, match="players"):
        eq.regrets(c, players=players)
    np.testing.assert_array_equal(eq.regrets(c, players=[np.int64(1)]), eq.regrets(c, players=[1]))


def test_switching_threshold_nan_is_refused():
    with pytest.raises(ValueError, match=r"threshold.*nan"):
        eq.switching_details(np.zeros((2, 3, 3)), float("nan"))


def test_compiled_kernels_have_one_specialisation_whatever_n():
    from baselines import _kernels

    kernels = (_kernels.regrets, _kernels.candidates, _kernels.nash, _kernels.best_scored)
    rng = np.random.default_rng(0)

    def decide(n):
        c = random_game(rng, n, integer=True)  # ties: several candidates, so Eq. 23 scores run
        eq.switching_details(c, -np.inf)
        eq.nash_details(c)
        eq.regrets(c, players=[0])

    for _ in range(3):
        decide(2)
    before = [len(k.signatures) for k in kernels]
    for n in (1, 3, 5, 7):
        decide(n)
    assert [len(k.signatures) for k in kernels] == before  # a new N compiles nothing
