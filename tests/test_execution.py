"""Where episodes run and what is kept of them: the `Runner` record, a study's `EpisodeLog`
(resume), the study folders' flags and the runner's command-line errors. The Ray backend
itself runs against a real head in tests/test_ray_backend.py."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gt_tracking_env import EnvConfig
from gt_tracking_harness import episodes
from gt_tracking_harness.episodes import EpisodeLog, EpisodeSpec, run_batched, run_many, study_log
from gt_tracking_harness.execution import Runner

ROOT = Path(__file__).resolve().parents[1]
ENV = EnvConfig(max_cycles=25)


def specs() -> list[EpisodeSpec]:
    return [EpisodeSpec("nash", "canonical", 0, 0.0, ENV, record=True),
            EpisodeSpec("nash", "seed-1", 1, 0.05, ENV), EpisodeSpec("straight", "seed-1", 1, 0.05, ENV)]


def _no_episode_may_run(*args, **kwargs):
    raise AssertionError("an episode ran that the log holds")


def test_a_logged_study_reads_its_finished_episodes_back_instead_of_running_them(tmp_path, monkeypatch):
    first = run_many(specs(), Runner(log=tmp_path / "log"))
    assert len(list((tmp_path / "log").glob("*.npz"))) == 3
    monkeypatch.setattr(episodes, "run_episode", _no_episode_may_run)
    monkeypatch.setattr(episodes, "_run_batch", _no_episode_may_run)
    for again in (run_many(specs(), Runner(log=tmp_path / "log")), run_batched(specs(), runner=Runner(log=tmp_path / "log"))):
        assert [r.metrics for r in again] == [r.metrics for r in first]
        assert first[0].traces and again[0].traces.keys() == first[0].traces.keys()
        for key, value in first[0].traces.items():
            np.testing.assert_array_equal(again[0].traces[key], value)


def test_episodes_that_differ_only_in_their_env_are_kept_apart(tmp_path):
    a = EpisodeSpec("nash", "seed-1", 1, 0.05, ENV)
    b = EpisodeSpec("nash", "seed-1", 1, 0.05, ENV.replace(formation=0.9))
    results = run_many([a, b], Runner(log=tmp_path))
    assert EpisodeLog.key(a) != EpisodeLog.key(b)
    assert EpisodeLog(tmp_path).get(b).metrics == results[1].metrics != results[0].metrics


def test_a_damaged_or_foreign_kept_episode_runs_again_said_in_one_line(tmp_path, capsys):
    spec_a, spec_b = specs()[1:]
    other = EpisodeSpec("straight", "seed-2", 2, 0.05, ENV)
    log = EpisodeLog(tmp_path)
    rows = run_many([spec_a, spec_b], Runner(log=tmp_path))
    log.path(spec_a).write_bytes(b"not a zip")
    log.path(other).write_bytes(log.path(spec_b).read_bytes())  # seed-1's row under seed-2's name
    assert log.get(spec_a) is None and not log.path(spec_a).exists()
    assert log.get(other) is None and not log.path(other).exists()
    notices = capsys.readouterr().err.strip().splitlines()
    assert len(notices) == 2 and all("runs again" in line for line in notices), notices
    again = run_many([spec_a, spec_b], Runner(log=tmp_path))
    assert again[1].metrics == rows[1].metrics  # read back
    assert untimed(again[0].metrics) == untimed(rows[0].metrics)  # run again


def untimed(row: dict) -> dict:
    return {k: v for k, v in row.items() if k != "decision_time_ms"}


def test_a_study_folder_is_refused_unless_resumed_or_overwritten(tmp_path):
    target = tmp_path / "scaling.json"
    log = study_log(target, resume=False, overwrite=False)
    assert log == tmp_path / "episodes" / "scaling"
    run_many(specs()[1:2], Runner(log=log))
    with pytest.raises(ValueError, match="holds the episodes of an interrupted run: pass --resume"):
        study_log(target, resume=False, overwrite=False)
    assert study_log(target, resume=True, overwrite=False) == log and any(log.glob("*.npz"))
    target.write_text("{}")
    with pytest.raises(ValueError, match="scaling.json' exists: pass --resume"):
        study_log(target, resume=False, overwrite=False)
    with pytest.raises(ValueError, match="--resume and --overwrite exclude each other"):
        study_log(target, resume=True, overwrite=True)
    assert study_log(target, resume=False, overwrite=True) == log and not any(log.glob("*.npz"))


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_a_runner_names_a_bad_worker_count(bad):
    with pytest.raises(ValueError, match=rf"workers must be a whole number >= 1, got {bad!r}"):
        Runner(workers=bad)


def _evaluate(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gt_tracking_harness.commands.evaluate_baselines", *args],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)


def test_the_ray_flags_fail_in_one_line_before_anything_runs(tmp_path):
    res = _evaluate("--policies", "straight", "--ray-ship-code", "--out", str(tmp_path))
    assert res.returncode == 2 and res.stderr.strip().endswith("--ray-ship-code goes with --ray-address"), res.stderr
    res = _evaluate("--policies", "straight", "--ray-address", " ", "--out", str(tmp_path))
    assert res.returncode == 2 and "--ray-address is empty" in res.stderr, res.stderr
    if importlib.util.find_spec("ray") is None:
        res = _evaluate("--policies", "straight", "--ray-address", "auto", "--out", str(tmp_path))
        assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
        assert "--ray-address needs Ray: pip install 'gt-tracking-env[ray]'" in res.stderr
    assert not (tmp_path / "metrics.csv").exists()


def test_a_refused_overwrite_keeps_the_kept_episodes(tmp_path):
    """--overwrite empties a study's kept episodes only once every other argument is accepted."""
    kept = tmp_path / "episodes" / "scaling" / "0123.npz"
    kept.parent.mkdir(parents=True)
    kept.write_bytes(b"an episode of an earlier run")
    res = subprocess.run([sys.executable, "-m", "gt_tracking_harness.commands.large_teams", "scaling", "--sizes", "99",
                          "--overwrite", "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode == 2 and "--sizes must be team sizes" in res.stderr, res.stderr
    assert kept.exists()


def _worker_state(module: str) -> tuple[int, bool]:
    return __import__("os").getpid(), module in sys.modules


def test_started_workers_preload_and_serve_the_next_run_then_go():
    """`start_workers` starts the pool the next `run_tasks` with as many workers runs on, each
    worker having imported the preloaded modules before its first task; once used, a second
    run starts its own; `stop_started_workers` ends a pool no run took."""
    import multiprocessing

    from gt_tracking_harness import execution

    execution.start_workers(2, preload=("json.tool",))  # a module nothing else imports
    started = {p.pid for p in multiprocessing.active_children()}
    seen: dict[int, tuple[int, bool]] = {}
    tasks = [(("json.tool",), k) for k in range(6)]
    execution.run_tasks(_worker_state, tasks, seen.__setitem__, Runner(workers=2), lambda k: ("probe", [k]))
    pids = {pid for pid, _ in seen.values()}
    assert pids <= started and all(loaded for _, loaded in seen.values())
    assert not execution._STARTED  # taken by that run: the next starts its own, without preloading
    again: dict[int, tuple[int, bool]] = {}
    execution.run_tasks(_worker_state, tasks[:2], again.__setitem__, Runner(workers=2), lambda k: ("probe", [k]))
    assert not {pid for pid, _ in again.values()} & pids and not any(loaded for _, loaded in again.values())
    execution.start_workers(2)
    unused = list(execution._STARTED[2]._processes)  # their pids (the executor keeps no public list)
    assert len(unused) == 2
    execution.stop_started_workers()
    assert not execution._STARTED
    # `Process.is_alive` is no witness here: the executor's own thread may reap a worker first,
    # after which `is_alive` answers True for good; ask the system instead
    deadline = time.monotonic() + 10
    while not all(_gone(pid) for pid in unused) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert all(_gone(pid) for pid in unused)


def _gone(pid: int) -> bool:
    """The process has ended: no such process, or a zombie not yet reaped."""
    import os

    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(") ", 1)[1].startswith("Z")
    except OSError:  # no /proc (not Linux): os.kill found it, so it runs
        return False


def _worker_threads(_: int) -> tuple[int, int]:
    import numba

    import gt_tracking_env

    return numba.get_num_threads(), gt_tracking_env.batched_env(2).n_threads


def test_pool_workers_share_the_cores_and_the_engine_defaults_to_their_share():
    """Each of W local workers runs its compiled loops on cores / W threads (two workers with
    two threads each would both step a large batch on every core); an engine made there
    without `n_threads` takes that count."""
    from gt_tracking_env.threads import MAX_THREADS
    from gt_tracking_harness import execution

    seen: dict[int, tuple[int, int]] = {}
    execution.run_tasks(_worker_threads, [((k,), k) for k in range(2)], seen.__setitem__, Runner(workers=2),
                        lambda k: ("probe", [k]))
    share = max(1, MAX_THREADS // 2)
    assert set(seen.values()) == {(share, share)}
