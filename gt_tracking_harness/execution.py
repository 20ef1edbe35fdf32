"""Where many runs execute: in this process, in a local process pool, or as the tasks of a Ray
cluster (`Runner`). `run_tasks` is the one loop every evaluation and study goes through:
results reported as they finish, a failing task losing only its own results, Ctrl-C (and
SIGTERM, see `cli.sigterm_as_ctrl_c`) stopping the rest and keeping what finished."""

from __future__ import annotations

import contextlib

import importlib
import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gt_tracking_env.threads import MAX_THREADS
from gt_tracking_env.validation import first_line

#: The packages a Ray cluster's workers import our tasks from; `connect_ray(ship_code=True)`
#: sends them (for nodes that do not have the project installed).
SHIPPED_PACKAGES = ("gt_tracking_env", "baselines", "gt_tracking_harness")
#: What is not sent with them: compiled caches (each node compiles its own).
SHIPPED_EXCLUDES = ["__pycache__", "*.pyc", "*.nbi", "*.nbc"]


@dataclass(frozen=True)
class Runner:
    """How a set of episodes runs.

    Attributes:
        workers: local worker processes (1: in this process); unused on Ray, whose scheduler
            runs one task per free CPU of the cluster.
        ray_address: a Ray cluster to run the tasks on ("auto", "HOST:PORT" or
            "ray://HOST:10001"; see `connect_ray`); None: the local pool.
        log: a folder that keeps each finished episode (`episodes.EpisodeLog`): a run that
            finds an episode there reads it back instead of running it, so an interrupted
            study resumes. None: nothing kept.
        progress: show a progress bar (episodes done / total) on stderr.
    """

    workers: int = 1
    ray_address: str | None = None
    log: Path | None = None
    progress: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.workers, int) or isinstance(self.workers, bool) or self.workers < 1:
            raise ValueError(f"workers must be a whole number >= 1, got {self.workers!r}")
        if self.ray_address is not None and (not isinstance(self.ray_address, str) or not self.ray_address.strip()):
            raise ValueError(f"ray_address must be 'auto', 'HOST:PORT' or 'ray://HOST:PORT', got {self.ray_address!r}")


class EpisodesFailed(RuntimeError):
    """Some episodes raised; every other episode ran and was reported (`on_done`)."""


def run_tasks(fn: Callable[..., Any], tasks: Sequence[tuple[tuple, Any]], finish: Callable[[Any, Any], None],
              runner: Runner, describe: Callable[[Any], tuple[str, list[int]]]) -> None:
    """`finish(key, fn(*args))` for every (args, key) of `tasks`, as the tasks complete: as Ray
    tasks with `runner.ray_address`, else in a spawned process pool when `runner.workers` > 1,
    else in this process. A task that raises loses only its own results: the others run on,
    then `EpisodesFailed` names each failed policy and its seeds (`describe(key)`). A
    KeyboardInterrupt (or any other BaseException) stops at once: the tasks not yet finished
    are cancelled and the workers ended; what finished has been reported."""
    failures: list[str] = []

    def failed(key: Any, err: BaseException) -> None:
        policy, seeds = describe(key)
        err = getattr(err, "cause", None) or err  # a Ray task's error: the task's own exception
        failures.append(f"policy {policy!r}, seeds {seeds}: {type(err).__name__}: {first_line(err)}")

    if runner.ray_address is not None:
        _run_on_ray(fn, tasks, finish, failed, runner.ray_address)
    elif runner.workers <= 1:
        for args, key in tasks:
            try:
                result = fn(*args)
            except Exception as err:  # noqa: BLE001 - reported with its policy and seeds below
                failed(key, err)
                continue
            finish(key, result)
    else:
        _run_in_pool(fn, tasks, finish, failed, runner.workers)
    if failures:
        raise EpisodesFailed(f"{len(failures)} of {len(tasks)} runs failed (the others' rows are kept): "
                             + "; ".join(failures))


# --- a local process pool ------------------------------------------------------------------------

#: Local pools started ahead of their tasks (`start_workers`), by worker count.
_STARTED: dict[int, ProcessPoolExecutor] = {}


def start_workers(workers: int, preload: Sequence[str] = ()) -> None:
    """Start `workers` local worker processes now for the next `run_tasks` with as many: each
    imports the harness and the modules `preload` names (e.g. "torch") while this process goes
    on, e.g. checking the policies (a worker's start took 0.5 s, torch 1.3 s more, 2026-12-22).
    Nothing for one worker. `stop_started_workers` ends them unused."""
    if workers <= 1 or workers in _STARTED:
        return
    pool = _new_pool(workers, tuple(preload))
    for _ in range(workers):  # the executor starts one process per task no idle worker can take
        pool.submit(os.getpid)
    _STARTED[workers] = pool


def stop_started_workers() -> None:
    """End the workers `start_workers` started that no `run_tasks` has used (e.g. a check failed)."""
    while _STARTED:
        _stop_pool(_STARTED.popitem()[1])


def _new_pool(workers: int, preload: tuple[str, ...]) -> ProcessPoolExecutor:
    # spawn, not fork: a forked child of a process that has loaded torch (PPO) can hang
    threads = max(1, MAX_THREADS // workers)  # the workers share the cores
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_pool_worker, initargs=(os.getpid(), preload, threads))


def _run_in_pool(fn: Callable[..., Any], tasks: Sequence[tuple[tuple, Any]], finish: Callable[[Any, Any], None],
                 failed: Callable[[Any, BaseException], None], workers: int) -> None:
    pool = _STARTED.pop(workers, None) or _new_pool(workers, ())
    try:
        futures = {pool.submit(fn, *args): key for args, key in tasks}
        for fut in as_completed(futures):
            try:
                result = fut.result()
            except Exception as err:  # noqa: BLE001 - a worker's exception, reported by the caller
                failed(futures[fut], err)
                continue
            finish(futures[fut], result)
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=False)  # every result is in: the workers' exits (0.6 s with torch) overlap what follows


def exit_with_parent(parent_pid: int, interval: float = 0.5) -> None:
    """Pool-worker initializer: a daemon thread ends this process within `interval` seconds
    of its parent's death (SIGKILL included, which no cleanup in the parent can catch); the
    resource tracker then sees its last writer go and exits too."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(interval)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _pool_worker(parent_pid: int, preload: tuple[str, ...] = (), threads: int = 1) -> None:
    """Pool-worker initializer: Ctrl-C is the parent's to handle (it ends the workers), the
    worker ends itself when the parent dies (`exit_with_parent`), its compiled loops use
    `threads` threads (its share of the cores: the engine's and the decisions' default), and it
    imports `preload` (one that is not installed is left to fail, with its message, in the
    task that needs it)."""
    import signal

    import numba

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    exit_with_parent(parent_pid)
    numba.set_num_threads(threads)
    for module in preload:
        with contextlib.suppress(ImportError):
            importlib.import_module(module)


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and end the workers now (shutdown alone would wait for the
    running tasks).

    A worker ended while it sends a result leaves the executor's manager thread waiting for
    the rest of that message (this process holds the pipe's other end, so no end-of-file
    comes), and the interpreter joins that thread at exit: it would never exit. Closing that
    end once the workers are gone gives the thread its end-of-file."""
    processes = list((getattr(pool, "_processes", None) or {}).values())  # the executor keeps no public list
    results = getattr(pool, "_result_queue", None)  # shutdown() forgets it
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5)
        if process.is_alive():
            process.kill()
            process.join(timeout=5)
    writer = getattr(results, "_writer", None)
    if writer is not None:
        writer.close()


# --- a Ray cluster ---------------------------------------------------------------------------------

def connect_ray(address: str, ship_code: bool = False) -> None:
    """Join the Ray cluster at `address` ("auto": the one started on this machine with `ray
    start --head`; "HOST:PORT": its GCS; "ray://HOST:10001": Ray Client), once per process.
    With `ship_code` our three packages travel to the workers (`runtime_env` py_modules): for
    nodes that have the dependencies but not this project (else they import it as installed).
    ValueError (one line) when Ray is not installed or the cluster cannot be joined."""
    try:
        import ray
    except ImportError:
        raise ValueError("--ray-address needs Ray: pip install 'gt-tracking-env[ray]'") from None
    if ray.is_initialized():
        return
    _check_reachable(address)
    runtime_env = None
    if ship_code:
        folders = [str(Path(importlib.import_module(name).__file__).parent) for name in SHIPPED_PACKAGES]
        runtime_env = {"py_modules": folders, "excludes": SHIPPED_EXCLUDES}
    try:
        ray.init(address=address, runtime_env=runtime_env, log_to_driver=False, logging_level="WARNING")
    except (ConnectionError, ValueError, RuntimeError, TimeoutError) as err:
        raise ValueError(f"--ray-address {address!r}: cannot join the Ray cluster ({first_line(err)})") from None


def _check_reachable(address: str) -> None:
    """ValueError unless something answers at a HOST:PORT address within 5 s (`ray.init` would
    retry for minutes); "auto" and other names are left to Ray."""
    import socket

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as err:
        raise ValueError(f"--ray-address {address!r}: nothing answers there ({first_line(err)}); start a head "
                         f"with 'ray start --head --port {port}' or give its address") from None


def _run_on_ray(fn: Callable[..., Any], tasks: Sequence[tuple[tuple, Any]], finish: Callable[[Any, Any], None],
                failed: Callable[[Any, BaseException], None], address: str) -> None:
    """Each task a Ray task of one CPU, results taken as they finish (`ray.wait`), as Ray's
    own examples do; on an interruption every task not finished is cancelled (a running one
    interrupted) and nothing more is reported."""
    import ray

    connect_ray(address)
    remote = ray.remote(num_cpus=1)(fn)
    pending = {remote.remote(*args): key for args, key in tasks}
    try:
        while pending:
            # a short timeout keeps this thread in Python, where Ctrl-C and SIGTERM arrive
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.5)
            for ref in ready:
                key = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as err:  # noqa: BLE001 - a task's exception, reported by the caller
                    failed(key, err)
                    continue
                finish(key, result)
    except BaseException:
        # not force=True: killing a running task's worker made Ray 2.61's driver abort now and
        # then in its reply handler for that task (a C++ check, exit 1); without force the task
        # gets a KeyboardInterrupt in Python, which our episodes reach within a control period
        for ref in pending:
            ray.cancel(ref)
        # and let the cancelled tasks end while the driver still runs: a task's reply arriving
        # while Ray shuts down at exit made Ray 2.61's driver abort there now and then (exit 1)
        with contextlib.suppress(Exception):  # the interruption is what the caller reports
            if pending:
                ray.wait(list(pending), num_returns=len(pending), timeout=10)
        raise
