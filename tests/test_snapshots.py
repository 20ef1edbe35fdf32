"""World snapshots: `snapshot()` / `restore()` on the single env and the batched engine.

The reference is the original itself: after a restore, the same actions must give what the
world gave after the snapshot was taken — bit for bit in free space, within 1e-9 m (and the same
contact counts) when contacts are in progress at the snapshot (chipmunk's contact cache, the
bodies' bias velocities and the space's last step length are carried)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from gt_tracking_env import _chipmunk, batched_env, parallel_env
from gt_tracking_env.physics import CONTACT_KINDS

#: Six robots in a tight ring among many obstacles under random turns: contacts every few steps.
CROWDED = {"scenario": "random", "n_robots": 6, "formation": 0.2, "n_obstacles": 12}


def _contacts(infos: dict) -> np.ndarray:
    return sum(infos[f"collisions_{kind}"] for kind in CONTACT_KINDS)


def _play(env, actions):
    """Observations, rewards and contact counts of the single env over `actions` (T, N)."""
    out = []
    for turns in actions:
        obs, rewards, _, _, infos = env.step(dict(zip(env.possible_agents, turns.tolist())))
        out.append((np.stack(list(obs.values())), list(rewards.values()),
                    [sum(i["collisions"].values()) for i in infos.values()]))
    return out


def test_single_env_restore_replays_free_space_bit_for_bit():
    env = parallel_env(init_noise=0.05)
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    for turns in rng.integers(0, 3, (200, 3)):
        env.step(dict(zip(env.agents, turns.tolist())))
    snap = env.snapshot()
    future = rng.integers(0, 3, (300, 3))
    first = _play(env, future)
    env.restore(snap)
    assert env.game_state() is snap.state
    second = _play(env, future)
    for (o1, r1, c1), (o2, r2, c2) in zip(first, second):
        assert np.array_equal(o1, o2) and r1 == r2 and c1 == c2


def _pushing(snap) -> bool:
    """Whether a cached contact carries an accumulated normal impulse (a warm start to give)."""
    return any(contact[5] > 0 for record in snap.contacts for contact in record[6])


def _crowded_snapshot(batch, steps, cached):
    """Step world 0 of `batch` with random turns until, past `steps`, chipmunk caches a contact
    with an impulse to warm-start (cached=True) or caches none (cached=False); its snapshot."""
    rng = np.random.default_rng(0)
    for k in range(2000):
        batch.step(rng.integers(0, 3, (batch.n_worlds, batch.n_robots)))
        if k >= steps:
            snap = batch.snapshot(0)
            if (_pushing(snap) if cached else not snap.contacts):
                return snap, rng
    raise AssertionError("no such step found")  # pragma: no cover


@pytest.mark.parametrize("cached", [True, False])
def test_batched_copies_follow_the_original_through_contacts(cached):
    batch = batched_env(3, n_threads=1, **CROWDED)
    batch.reset(seed=3)
    snap, rng = _crowded_snapshot(batch, 60 if cached else 5, cached)
    batch.restore(snap, [1, 2])  # other scenarios: both spaces are built afresh
    counts, deviation = np.zeros(3), 0.0
    for turns in rng.integers(0, 3, (400, batch.n_robots)):
        _, _, _, _, infos = batch.step(np.repeat(turns[None], 3, axis=0))
        counts += _contacts(infos).sum(axis=1)
        positions = batch.game_arrays().positions
        deviation = max(deviation, float(np.abs(positions[1:] - positions[0]).max()))
    assert counts[0] > 10, "the crowded case must hold contacts"
    assert counts[1] == counts[2] == counts[0]  # a contact in progress is not counted again
    assert deviation < 1e-9


def test_a_contact_in_progress_continues_in_the_copy():
    """Right after a snapshot with a cached contact, the copy's first steps equal the original's
    exactly (the same contact, warm-started by the same impulses and bias velocities)."""
    batch = batched_env(2, n_threads=1, **CROWDED)
    batch.reset(seed=3)
    snap, rng = _crowded_snapshot(batch, 60, cached=True)
    batch.restore(snap, 1)  # another scenario: a fresh space, which has never stepped
    # the warm start is scaled by the space's last step length (a fresh space has none); in the
    # contacts found here the solver converges to the same bits either way, so it is checked here
    spaces = [batch._worlds[w].space for w in (0, 1)]
    assert _chipmunk.time_step(spaces[1]) == _chipmunk.time_step(spaces[0]) > 0
    # (every field but `swapped`, which chipmunk derives again from the handlers at each touch)
    carried = sorted(r[:7] + r[8:] for r in _chipmunk.contact_cache(spaces[1], batch._worlds[1].shapes))
    assert carried == sorted(r[:7] + r[8:] for r in snap.contacts)
    for turns in rng.integers(0, 3, (5, batch.n_robots)):
        batch.step(np.repeat(turns[None], 2, axis=0))
        positions = batch.game_arrays().positions
        assert np.array_equal(positions[0], positions[1])


def test_taking_a_snapshot_changes_nothing():
    runs = []
    for take in (False, True):
        batch = batched_env(1, n_threads=1, **CROWDED)
        batch.reset(seed=3)
        rng = np.random.default_rng(0)
        for k in range(300):
            if take and k % 7 == 0:
                batch.snapshot(0)
            batch.step(rng.integers(0, 3, (1, batch.n_robots)))
        runs.append(batch.game_arrays().positions.copy())
    assert np.array_equal(runs[0], runs[1])


def test_one_snapshot_into_many_worlds_and_again():
    """A single env's snapshot into worlds of a batched engine (other scenarios: rebuilt), then
    again into the same worlds after they moved (their spaces reused): every copy follows the
    single env."""
    env = parallel_env(scenario="random", init_noise=0.05)
    env.reset(seed=7)
    rng = np.random.default_rng(1)
    for turns in rng.integers(0, 3, (100, 3)):
        env.step(dict(zip(env.agents, turns.tolist())))
    snap = env.snapshot()
    batch = batched_env(5, n_threads=1, scenario="random", init_noise=0.05)
    batch.reset(seed=0)
    future = rng.integers(0, 3, (150, 3))
    reference = _play(env, future)
    for _ in range(2):
        batch.restore(snap, np.array([0, 2, 3]))
        assert np.array_equal(batch.observations[2], batch.observations[0])
        for (obs, rewards, _), turns in zip(reference, future):
            batch.step(np.repeat(turns[None], 5, axis=0))
            for w in (0, 2, 3):
                assert np.array_equal(batch.observations[w], obs) and batch.costs[w].tolist() == [-r for r in rewards]


def test_copy_worlds_branches_one_world_into_others_through_contacts():
    """`copy_worlds(source, targets)`: the targets step as the source does (the same actions),
    contacts included; the source and the worlds not named go on as they were."""
    batch = batched_env(4, n_threads=1, **CROWDED)
    batch.reset(seed=3)
    rng = np.random.default_rng(5)
    for turns in rng.integers(0, 3, (40, 4, 6)):
        batch.step(turns)
    source, untouched = batch.observations[1].copy(), batch.observations[3].copy()
    batch.copy_worlds(1, [0, 2])
    for w, expected in ((0, source), (1, source), (2, source), (3, untouched)):
        assert np.array_equal(batch.observations[w], expected), w
    assert not np.array_equal(untouched, source)
    contacts = 0
    for turns in rng.integers(0, 3, (80, 6)):
        _, rewards, _, _, infos = batch.step(np.repeat(turns[None], 4, axis=0))
        contacts += int(_contacts(infos)[1].sum())
        for w in (0, 2):
            assert np.allclose(batch.game_arrays().positions[w], batch.game_arrays().positions[1], atol=1e-9)
            assert np.array_equal(_contacts(infos)[w], _contacts(infos)[1]) and np.allclose(rewards[w], rewards[1])
    assert contacts > 0  # the copies went through contacts


def test_restore_into_a_world_caching_contacts_of_its_own():
    """A target whose space caches a contact of its own is rebuilt: the contact must not leak
    into the copy (it would be counted or warm-started there)."""
    batch = batched_env(2, n_threads=1, **CROWDED)
    batch.reset(seed=3)
    snap, rng = _crowded_snapshot(batch, 30, cached=False)
    for _ in range(2000):  # world 1 into a contact of its own
        batch.step(rng.integers(0, 3, (2, batch.n_robots)))
        if batch.snapshot(1).contacts:
            break
    batch.restore(snap, 1)
    clean = batched_env(1, n_threads=1, **CROWDED)
    clean.reset(seed=99)
    clean.restore(snap, 0)
    for turns in rng.integers(0, 3, (200, batch.n_robots)):
        _, _, _, _, a = batch.step(np.stack([turns, turns]))
        _, _, _, _, b = clean.step(turns[None])
        assert np.array_equal(_contacts(a)[1], _contacts(b)[0])
        assert np.abs(batch.game_arrays().positions[1] - clean.game_arrays().positions[0]).max() < 1e-9


def test_going_back_one_step_before_a_contact_counts_it_again():
    """A world restored to the step before its contact began: its space (reused: the same
    scenario) still caches that contact and must drop it, or the contact, met again at once,
    would not be counted as begun."""
    batch = batched_env(1, n_threads=1, **CROWDED)
    batch.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(2000):
        before = batch.snapshot(0)
        turns = rng.integers(0, 3, (1, batch.n_robots))
        _, _, _, _, infos = batch.step(turns)
        began = _contacts(infos)[0]
        if began.sum() and not before.contacts:
            break
    batch.restore(before, 0)
    _, _, _, _, again = batch.step(turns)
    assert np.array_equal(_contacts(again)[0], began)


def test_restored_world_continues_its_generator_across_auto_resets():
    batch = batched_env(2, n_threads=1, scenario="random", max_cycles=30)
    batch.reset(seed=5)
    for _ in range(10):
        batch.step(np.ones((2, 3), dtype=np.int64))
    batch.restore(batch.snapshot(0), 1)
    for _ in range(100):  # three auto-resets: the same new scenarios in both
        obs, *_ = batch.step(np.ones((2, 3), dtype=np.int64))
        assert np.array_equal(obs[0], obs[1])
    assert np.array_equal(batch.scenario(0).obstacles, batch.scenario(1).obstacles)


def test_single_env_restore_then_copy_and_end_of_episode():
    env = parallel_env(max_cycles=40)
    env.reset(seed=1)
    for _ in range(39):
        env.step(dict.fromkeys(env.agents, 1))
    snap = env.snapshot()
    env.step(dict.fromkeys(env.agents, 1))
    assert env.agents == []  # truncated
    env.restore(snap)
    assert env.agents == env.possible_agents and env._step_count == 39
    clone = copy.deepcopy(env)  # replays the restored episode from its start
    assert np.array_equal(clone.game_state().positions, env.game_state().positions)
    _, _, _, truncations, _ = env.step(dict.fromkeys(env.agents, 1))
    assert all(truncations.values())


def test_a_fresh_env_continues_another_envs_snapshot_and_its_next_episode():
    env = parallel_env(scenario="random", max_cycles=50)
    env.reset(seed=11)
    for _ in range(20):
        env.step(dict.fromkeys(env.agents, 2))
    snap = env.snapshot()
    other = parallel_env(scenario="random", max_cycles=50)  # never reset
    other.restore(snap)
    for e in (env, other):
        while e.agents:
            e.step(dict.fromkeys(e.agents, 0))
    assert np.array_equal(env.game_state().positions, other.game_state().positions)
    first, _ = env.reset()  # unseeded: the generator continues from the episode's start
    second, _ = other.reset()
    assert all(np.array_equal(first[a], second[a]) for a in first)


def test_long_episode_copies_without_recursion():
    env = parallel_env()
    env.reset(seed=0)
    for _ in range(3000):
        env.step(dict.fromkeys(env.agents, 1))
    clone = copy.deepcopy(env)
    assert np.array_equal(clone.game_state().positions, env.game_state().positions)


def test_bad_snapshots_are_refused():
    env = parallel_env()
    with pytest.raises(RuntimeError, match="before reset"):
        env.snapshot()
    env.reset(seed=0)
    with pytest.raises(TypeError, match="EnvSnapshot"):
        env.restore({"positions": 0})
    other = parallel_env(n_robots=4)
    other.reset(seed=0)
    with pytest.raises(ValueError, match="n_robots=4 against 3"):
        env.restore(other.snapshot())
    batch = batched_env(2, n_threads=1)
    batch.reset(seed=0)
    with pytest.raises(TypeError, match="WorldSnapshot"):
        batch.restore(object(), 0)
    for bad in (2, -1, [0, 5], np.ones(3, dtype=bool), 1.0, True):
        with pytest.raises(ValueError, match="world"):
            batch.restore(env.snapshot(), bad)
    with pytest.raises(ValueError, match="world must be an index"):
        batch.snapshot(2)
    batch.close()
    with pytest.raises(RuntimeError, match="closed"):
        batch.snapshot(0)


# --- the file form (snapshots_to_bytes / snapshots_from_bytes) ---------------------------------


def _crowded_snapshots():
    from gt_tracking_env.batched import snapshots_to_bytes

    env = batched_env(4, max_cycles=300, **CROWDED)
    env.reset(seed=11)
    rng = np.random.default_rng(5)
    for _ in range(250):
        env.step(rng.integers(0, 3, (4, 6)))
        snaps = [env.snapshot(w) for w in range(4)]
        if sum(len(s.contacts) for s in snaps) >= 2:  # contacts cached at the snapshot
            break
    assert sum(len(s.contacts) for s in snaps) >= 2
    return env, rng, snaps, snapshots_to_bytes(snaps)


def test_snapshots_through_bytes_lose_nothing():
    """Written to bytes (the trainers' checkpoints hold them) and read back into another engine:
    the world continues exactly as from the snapshots in memory (bit for bit, cached contacts
    and auto-resets included), and as the original within restore's 1e-9 m through contacts."""
    from gt_tracking_env.batched import snapshots_from_bytes

    env, rng, snaps, data = _crowded_snapshots()
    from_memory, from_bytes = (batched_env(4, max_cycles=300, **CROWDED) for _ in range(2))
    for engine, source in ((from_memory, snaps), (from_bytes, snapshots_from_bytes(data))):
        engine.reset(seed=99)
        for w, snap in enumerate(source):
            engine.restore(snap, w)
    assert np.array_equal(from_bytes.observations, env.observations)
    for _ in range(400):  # past every world's end of episode
        turns = rng.integers(0, 3, (4, 6))
        a, b, c = env.step(turns), from_memory.step(turns), from_bytes.step(turns)
        assert np.array_equal(b[0], c[0]) and np.array_equal(b[1], c[1])
        assert np.array_equal(_contacts(b[4]), _contacts(c[4])) and np.array_equal(_contacts(a[4]), _contacts(c[4]))
        assert np.abs(env.game_arrays().positions - from_bytes.game_arrays().positions).max() < 1e-9


def _edit(data, change):
    """`data` (snapshots_to_bytes) with `change(arrays, meta)` applied."""
    import io
    import json

    with np.load(io.BytesIO(data)) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = json.loads(str(arrays["meta"]))
    change(arrays, meta)
    arrays["meta"] = np.array(json.dumps(meta))
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def _first_contact(meta):
    return next(w for w in meta["worlds"] if w["contacts"])["contacts"][0]


@pytest.mark.parametrize("change, message", [
    (lambda a, m: m.update(format="other/1"), "its format is not"),
    (lambda a, m: a.update(row_0=a["row_0"].astype(np.float32)), "world 0's row is float32"),
    (lambda a, m: a.update(obstacles_1=np.full((2, 2), np.nan)), "world 1's scenario holds non-finite values"),
    (lambda a, m: a.pop("waypoints_2"), "waypoints_2"),
    (lambda a, m: _first_contact(m).__setitem__(0, 10**6), "is not one of the world's"),
    (lambda a, m: _first_contact(m).__setitem__(1, -1), "is not one of the world's"),
    (lambda a, m: _first_contact(m).__setitem__(9, 9), "state 9"),
    (lambda a, m: _first_contact(m).__setitem__(8, -1), "age -1"),
    (lambda a, m: _first_contact(m).__setitem__(8, 2**32), f"age {2**32}"),
    (lambda a, m: _first_contact(m).__setitem__(6, _first_contact(m)[6] * 3), "more contacts than an arbiter holds"),
    (lambda a, m: _first_contact(m)[6][0].__setitem__(2, "x"), "'x' is not a finite number"),
    (lambda a, m: m["worlds"][0].update(time_step=-1), "time step is -1"),
])
def test_a_damaged_snapshot_file_is_one_clear_error(change, message):
    from gt_tracking_env.batched import snapshots_from_bytes

    *_, data = _crowded_snapshots()
    with pytest.raises(ValueError, match="not snapshots we can restore") as err:
        snapshots_from_bytes(_edit(data, change))
    assert message in str(err.value)
    with pytest.raises(ValueError, match="not snapshots we can restore"):
        snapshots_from_bytes(data[:len(data) // 2])


def test_a_contact_parted_substeps_ago_restores_into_a_fresh_space():
    """A cached contact whose bodies parted two substeps before the snapshot (chipmunk keeps it
    three) is older than a fresh space's clock: its stamp wraps as chipmunk's unsigned clock
    does (the rollout planner once crashed in cffi here), and the copy follows the original."""
    batch = batched_env(2, n_threads=1, **CROWDED)
    batch.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(3000):
        batch.step(rng.integers(0, 3, (batch.n_worlds, batch.n_robots)))
        snap = batch.snapshot(0)
        if any(record[8] >= 2 for record in snap.contacts):
            break
    else:  # pragma: no cover
        raise AssertionError("no contact parted two substeps before a step's end")
    batch.restore(snap, 1)  # another scenario: a fresh space, its clock behind the contact's age
    assert _chipmunk.timestamp(batch._worlds[1].space) < max(record[8] for record in snap.contacts)
    carried = sorted(r[:7] + r[8:] for r in _chipmunk.contact_cache(batch._worlds[1].space, batch._worlds[1].shapes))
    assert carried == sorted(r[:7] + r[8:] for r in snap.contacts)
    counts = np.zeros(2)
    for turns in rng.integers(0, 3, (50, batch.n_robots)):
        _, _, _, _, infos = batch.step(np.repeat(turns[None], 2, axis=0))
        counts += _contacts(infos).sum(axis=1)
        positions = batch.game_arrays().positions
        assert np.abs(positions[1] - positions[0]).max() < 1e-9
    assert counts[0] == counts[1]
