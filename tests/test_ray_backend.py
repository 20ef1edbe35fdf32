"""The evaluation and the studies on a real Ray cluster (`--ray-address`): a head started here
by `ray start --head`, the commands run against it in subprocesses, their rows compared with
the local pool's (skipped without Ray; `make test-rllib` runs it in the RLlib venv)."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg", "RAY_USAGE_STATS_ENABLED": "0"}
RAY = str(Path(sys.executable).parent / "ray")
TIMING = {"decision_time_ms"}  # the one column that may differ between runs
pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def head():
    """A Ray head of 2 CPUs, as a user starts one (token first, then `ray start --head`); ended
    with its process group."""
    subprocess.run([RAY, "get-auth-token", "--generate"], capture_output=True, check=True, env=ENV)
    port = _free_port()
    proc = subprocess.Popen([RAY, "start", "--head", "--block", f"--port={port}", "--num-cpus=2",
                             "--include-dashboard=false", "--disable-usage-stats"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV, start_new_session=True)
    address = f"127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while subprocess.run([RAY, "status", f"--address={address}"], capture_output=True, env=ENV).returncode != 0:
        assert proc.poll() is None and time.monotonic() < deadline, "the Ray head did not start"
        time.sleep(1)
    yield address
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)


def command(module: str, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    res = subprocess.run([sys.executable, "-m", f"gt_tracking_harness.commands.{module}", *args], cwd=ROOT,
                         capture_output=True, text=True, env=ENV, timeout=900)
    if check:
        assert res.returncode == 0, f"{module} {' '.join(args)}:\n{res.stderr[-3000:]}"
    return res


def rows_of(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(open(path))]


EVALUATION = ["--policies", "straight,nash,switching", "--seeds", "0,1,2", "--max-cycles", "60", "--no-figures",
              "--quiet"]


@pytest.fixture(scope="module")
def local_rows(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    command("evaluate_baselines", *EVALUATION, "--workers", "2", "--out", str(out))
    return rows_of(out / "metrics.csv")


@pytest.mark.parametrize("batched", [False, True])
def test_the_evaluation_on_ray_gives_the_local_rows(head, local_rows, tmp_path, batched):
    """Each episode (or batch of worlds) a Ray task: the same rows as the local pool, every
    column but the decision time, in the same order."""
    command("evaluate_baselines", *EVALUATION, "--ray-address", head, *(["--batched"] if batched else []),
            "--out", str(tmp_path))
    assert rows_of(tmp_path / "metrics.csv") == local_rows


def _interrupt_after_the_first_row(args: list[str], out: Path) -> tuple[int, str, float]:
    """Run the evaluation into `out`, SIGINT it once a row is written: (status, stderr, seconds to exit)."""
    proc = subprocess.Popen([sys.executable, "-m", "gt_tracking_harness.commands.evaluate_baselines", *args,
                             "--out", str(out)], cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        metrics = out / "metrics.csv"
        deadline = time.monotonic() + 300
        while not (metrics.exists() and len(rows_of(metrics)) >= 1):
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()[-2000:]
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGINT)
        start = time.monotonic()
        _, err = proc.communicate(timeout=60)
        return proc.returncode, err, time.monotonic() - start
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


def test_an_interrupted_ray_evaluation_keeps_its_rows_cancels_the_rest_and_resumes(head, tmp_path):
    """SIGINT after the first rows: exit 130 within seconds, finished rows kept, the cluster's
    CPUs free again (the outstanding tasks cancelled); --resume finishes with the rows of an
    uninterrupted run."""
    args = ["--policies", "nash,switching", "--seeds", ",".join(map(str, range(8))), "--max-cycles", "400",
            "--no-figures", "--ray-address", head]
    for attempt in range(3):
        out = tmp_path / f"a{attempt}"
        status, err, seconds = _interrupt_after_the_first_row(args, out)
        # Ray 2.61's driver crashed now and then in its own C++ code on the way out (status 1 and
        # a C++ stack, seen in CI once in about six runs, and twice in a row once on a loaded
        # machine): its bug, retried twice
        if not (status == 1 and "libc.so" in err):
            break
        _wait_for_free_cpus(head)
    assert status == 130 and seconds < 20, (status, err[-2000:])
    assert "interrupted" in err and "rerun with --resume" in err and "Traceback" not in err, err[-2000:]
    metrics = out / "metrics.csv"
    kept = rows_of(metrics)
    assert 1 <= len(kept) < 18
    _wait_for_free_cpus(head)
    command("evaluate_baselines", *args, "--quiet", "--resume", "--out", str(out))
    command("evaluate_baselines", *args, "--quiet", "--out", str(tmp_path / "b"))
    resumed = rows_of(metrics)
    assert all(row in resumed for row in kept)  # what finished before the interruption stays as it was
    assert sorted(map(json.dumps, resumed)) == sorted(map(json.dumps, rows_of(tmp_path / "b" / "metrics.csv")))


def _wait_for_free_cpus(address: str, timeout: float = 30) -> None:
    deadline = time.monotonic() + timeout
    while True:
        status = subprocess.run([RAY, "status", f"--address={address}"], capture_output=True, text=True, env=ENV)
        if "0.0/2.0 CPU" in status.stdout:
            return
        assert time.monotonic() < deadline, f"tasks still run after the interruption:\n{status.stdout}"
        time.sleep(1)


_LIVING_DRIVER = """
import signal, sys, threading, time
import ray
from gt_tracking_env import EnvConfig
from gt_tracking_harness.episodes import episode_specs, run_many
from gt_tracking_harness.execution import Runner

specs = episode_specs(["nash", "switching"], range(8), 0.05, env=EnvConfig(max_cycles=3000))
threading.Timer(8.0, signal.raise_signal, (signal.SIGINT,)).start()  # Ctrl-C while the tasks run
try:
    run_many(specs, Runner(ray_address=sys.argv[1]), on_done=lambda spec, result: print("done", flush=True))
except KeyboardInterrupt:
    deadline = time.monotonic() + 10
    while ray.available_resources().get("CPU", 0) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    print("free CPUs", ray.available_resources().get("CPU", 0), flush=True)
"""


def test_an_interrupted_run_cancels_its_tasks_while_the_driver_lives_on(head):
    """In a process that goes on after Ctrl-C (a notebook, a user's script), the tasks not
    finished are cancelled at once: the cluster's CPUs are free within seconds, not when the
    queued episodes would have run."""
    for _ in range(2):  # Ray 2.61's driver aborted now and then in its gRPC reply handler after a forced cancel
        res = subprocess.run([sys.executable, "-c", _LIVING_DRIVER, head], capture_output=True, text=True, env=ENV,
                             cwd=ROOT, timeout=600)
        if "free CPUs" in res.stdout or res.returncode == 0:  # it got to count the CPUs: judged below
            break
    assert "free CPUs 2.0" in res.stdout, res.stdout + res.stderr[-2000:]
    assert res.stdout.count("done") < 18, res.stdout  # interrupted before its 18 episodes ended


def test_a_failing_task_on_ray_loses_only_its_rows_and_names_its_policy(head, tmp_path):
    res = command("evaluate_baselines", "--policies", "straight,switching", "--seeds", "0", "--max-cycles", "30",
                  "--params", "K1=1e308,K2=1e308", "--no-figures", "--quiet", "--ray-address", head,
                  "--out", str(tmp_path), check=False)
    assert res.returncode == 1 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert "policy 'straight'" in res.stderr and "policy 'switching'" in res.stderr and "not finite" in res.stderr
    assert "RayTaskError" not in res.stderr  # the task's own error, not Ray's wrapper


def test_a_study_on_ray_gives_the_local_rows_and_resumes_from_its_kept_episodes(head, tmp_path):
    study = ["scaling", "--sizes", "3,4", "--episodes", "2", "--max-cycles", "30", "--policies", "nash,straight",
             "--quiet"]
    command("large_teams", *study, "--workers", "2", "--out", str(tmp_path / "local"))
    command("large_teams", *study, "--ray-address", head, "--out", str(tmp_path / "ray"))

    def rows(folder: Path) -> list[dict]:
        return [{k: v for k, v in r.items() if k not in TIMING}
                for r in json.loads((folder / "scaling_episodes.json").read_text())]

    assert rows(tmp_path / "ray") == rows(tmp_path / "local")
    kept = sorted((tmp_path / "ray" / "episodes" / "scaling").glob("*.npz"))
    assert len(kept) == 8
    kept[0].unlink()  # as if it had been running when the study was interrupted
    (tmp_path / "ray" / "scaling.json").unlink()
    res = command("large_teams", *study[:-1], "--ray-address", head, "--resume", "--out", str(tmp_path / "ray"))
    assert "7 from" in res.stderr  # the progress bar: 7 of 8 episodes read back, one run
    assert rows(tmp_path / "ray") == rows(tmp_path / "local")


def test_shipped_code_runs_on_workers_that_import_it_from_the_cluster(head, tmp_path):
    """--ray-ship-code: the workers import the packages Ray unpacked (runtime_env py_modules),
    and the rows are the local ones."""
    args = ["--policies", "straight", "--seeds", "0", "--max-cycles", "20", "--no-figures", "--quiet"]
    command("evaluate_baselines", *args, "--out", str(tmp_path / "local"), "--workers", "1")
    command("evaluate_baselines", *args, "--ray-address", head, "--ray-ship-code", "--out", str(tmp_path / "ray"))
    assert rows_of(tmp_path / "ray" / "metrics.csv") == rows_of(tmp_path / "local" / "metrics.csv")


def test_where_packages_are_imported_from_on_ray(head):
    """What `--ray-ship-code` changes: without it the workers import the installed project,
    with it the copy Ray unpacked."""
    probe = (
        "import ray, sys\n"
        "from gt_tracking_harness.execution import connect_ray\n"
        "connect_ray(sys.argv[1], ship_code=sys.argv[2] == 'ship')\n"
        "@ray.remote\n"
        "def where():\n"
        "    import gt_tracking_env\n"
        "    return gt_tracking_env.__file__\n"
        "print(ray.get(where.remote()))\n"
    )
    installed = subprocess.run([sys.executable, "-c", probe, head, "installed"], capture_output=True, text=True,
                               env=ENV, cwd="/", timeout=300, check=True).stdout.strip().splitlines()[-1]
    shipped = subprocess.run([sys.executable, "-c", probe, head, "ship"], capture_output=True, text=True,
                             env=ENV, cwd="/", timeout=300, check=True).stdout.strip().splitlines()[-1]
    assert installed == str(ROOT / "gt_tracking_env" / "__init__.py")
    assert "runtime_resources" in shipped and shipped != installed


def test_an_address_where_nothing_answers_fails_at_once_in_one_line(tmp_path):
    start = time.monotonic()
    res = command("evaluate_baselines", "--policies", "straight", "--seeds", "0", "--ray-address",
                  f"127.0.0.1:{_free_port()}", "--out", str(tmp_path), check=False)
    assert res.returncode == 2 and time.monotonic() - start < 60, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "nothing answers there" in res.stderr, res.stderr
    assert not (tmp_path / "metrics.csv").exists()
