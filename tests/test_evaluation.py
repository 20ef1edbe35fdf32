"""Evaluation: metrics on hand-made trajectories, a short end-to-end run, workers and resume."""

import csv
import math
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gt_tracking_harness import metrics as ev

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "evaluate_baselines.py"


def test_formation_error_by_hand():
    pos = np.array([[[0.0, 0.0], [1.0, 0.0]], [[0.0, 0.0], [1.0, 0.0]]])
    slots = np.array([[[0.0, 0.0], [1.0, 0.0]], [[0.0, 0.3], [1.0, -0.4]]])
    np.testing.assert_allclose(ev.formation_errors(pos, slots), [0.0, 0.35])


def test_order_reversal_by_hand():
    slots = np.array([[[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]] * 3)
    pos = np.array([
        [[-0.9, 0.0], [0.9, 0.1], [0.0, 0.8]],  # own slots
        [[0.9, 0.0], [-0.9, 0.0], [0.0, 0.9]],  # robots 0 and 1 swapped
        [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]],  # all at one point: every assignment ties
    ])
    assert ev.order_reversed(pos, slots).tolist() == [False, True, False]


def reversed_by_hungarian(pos, slots, tol=1e-9):
    """The definition: per step, the Hungarian method's best assignment beats the identity by > tol."""
    from scipy.optimize import linear_sum_assignment

    out = []
    for p, s in zip(pos, slots):
        costs = np.linalg.norm(p[:, None, :] - s[None, :, :], axis=-1)
        rows, cols = linear_sum_assignment(costs)
        out.append(bool(costs[rows, cols].sum() < np.trace(costs) - tol))
    return out


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
def test_order_reversal_equals_the_hungarian_method_at_every_team_size(n):
    rng = np.random.default_rng(n)
    slots = rng.normal(0, 1, (300, n, 2))
    pos = slots + rng.normal(0, 0.8, (300, n, 2))  # many steps with a nearer slot than one's own
    # crafted: robots 0 and 1 on each other's slots (reversed); all at one point (every
    # assignment ties: not reversed); robots 0 and 1 both halfway between their slots (the
    # identity and the swap tie: not reversed), the others on their own slots
    swapped = slots[:3].copy()
    swapped[0, [0, 1]] = swapped[0, [1, 0]]
    swapped[1] = 0.0
    swapped[2, 0] = swapped[2, 1] = (slots[2, 0] + slots[2, 1]) / 2
    pos = np.concatenate([pos, swapped])
    slots = np.concatenate([slots, slots[:3]])
    expected = reversed_by_hungarian(pos, slots)
    assert expected[-3:] == [True, False, False]
    assert ev.order_reversed(pos, slots).tolist() == expected
    assert 0 < sum(expected) < len(expected)  # both kinds of step are there


def test_min_clearance_by_hand():
    pos = np.array([[[0.0, 0.0], [0.5, 0.0]]])
    target = np.array([[0.0, 1.0]])
    obstacles = np.array([[0.0, -0.4]])
    # gaps: robot-robot 0.5-0.18, robot0-obstacle 0.4-0.19=0.21, robot0-target 1-0.18
    assert ev.min_clearances(pos, target, obstacles, 0.09, 0.1)[0] == pytest.approx(0.21)


def test_communication_ratio_against_always_stackelberg():
    assert ev.communication_ratio(400, 100, 3) == 1.0  # Stackelberg every step: N + 1 = 4
    assert ev.communication_ratio(308, 100, 3) == pytest.approx(0.77)
    assert ev.communication_ratio(0, 100, 3) == 0.0


def run_script(*args, check=True):
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, check=check, cwd=ROOT
    )


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    run_script("--policies", "nash,stackelberg,switching,straight", "--seeds", "0,1", "--max-cycles", "300",
               "--workers", "2", "--gif", "--out", str(out), "--quiet")
    return out


@pytest.mark.slow
def test_short_run_writes_every_file(short_run):
    for name in ("metrics.csv", "summary.md", "summary.json", "trajectories.png", "max_cost.png",
                 "switching_mode.png", "communication.png", "episode_switching.gif"):
        assert (short_run / name).stat().st_size > 0, name
    rows = list(csv.DictReader(open(short_run / "metrics.csv")))
    assert len(rows) == 4 * 3  # 4 policies x (canonical + 2 seeds)
    assert {r["episode"] for r in rows} == {"canonical", "seed-0", "seed-1"}
    assert all(r["steps"] == "300" for r in rows)
    by = {(r["policy"], r["episode"]): r for r in rows}
    assert float(by[("stackelberg", "seed-0")]["comm_ratio"]) == 1.0
    assert float(by[("nash", "seed-0")]["comm_ratio"]) == 0.0
    assert 0 <= float(by[("switching", "seed-0")]["comm_ratio"]) <= 1
    summary = json.loads((short_run / "summary.json").read_text())
    assert summary["policies"]["nash"]["episodes"]["mean"] == 3
    claims = {c["claim"] for c in summary["paper_claims"]}
    assert any("77.1" in c["paper"] for c in summary["paper_claims"]) and len(claims) >= 4
    md = (short_run / "summary.md").read_text()
    assert "| switching |" in md and "± " in md


@pytest.mark.slow
def test_results_identical_for_one_and_two_workers(short_run, tmp_path):
    run_script("--policies", "nash,stackelberg,switching,straight", "--seeds", "0,1", "--max-cycles", "300",
               "--workers", "1", "--no-figures", "--out", str(tmp_path), "--quiet")
    one = [{k: v for k, v in r.items() if k != "decision_time_ms"} for r in csv.DictReader(open(tmp_path / "metrics.csv"))]
    two = [{k: v for k, v in r.items() if k != "decision_time_ms"} for r in csv.DictReader(open(short_run / "metrics.csv"))]
    assert one == two


@pytest.mark.slow
def test_resume_skips_finished_episodes(tmp_path):
    args = ["--policies", "nash,straight", "--max-cycles", "50", "--no-figures", "--out", str(tmp_path), "--quiet"]
    run_script(*args, "--seeds", "0")
    first = (tmp_path / "metrics.csv").read_text()
    run_script(*args, "--seeds", "0,1", "--resume")
    rows = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    assert len(rows) == 2 * 3
    kept = first.splitlines()[1]
    assert kept in (tmp_path / "metrics.csv").read_text()  # finished rows kept verbatim, not re-run


@pytest.mark.slow
@pytest.mark.parametrize(
    "args,message",
    [
        (["--policies", "nash,bogus"], "unknown policy 'bogus'"),
        (["--scenario", "maze"], "invalid choice: 'maze'"),
        (["--episodes", "0"], "positive integer"),
        (["--max-cycles", "-5"], "positive integer"),
        (["--workers", "x"], "positive integer"),
        (["--ppo", "/nonexistent/model.zip"], "does not exist"),
        (["--actor", "/nonexistent/actor.pt"], "does not exist"),
        (["--actor", "baselines/models/actor_n3.pt", "--n-robots", "4"], "does not match the env's"),
        (["--out", "/proc/forbidden"], "error"),
    ],
)
def test_bad_arguments_one_line_exit_2(args, message):
    res = run_script(*args, "--quiet", check=False)
    assert res.returncode == 2
    assert message in res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_evaluation_script_with_ppo_model(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from gt_tracking_harness.training import without_log_folder

    import gt_tracking_env
    from gt_tracking_harness.vector import ParallelEnvVec

    root = ROOT
    venv = ParallelEnvVec([lambda: gt_tracking_env.parallel_env(scenario="random", max_cycles=40)])
    model = without_log_folder(PPO("MlpPolicy", venv, n_steps=32, batch_size=48, n_epochs=1, verbose=0, device="cpu"))
    model.learn(total_timesteps=64)
    model.save(tmp_path / "m.zip")
    script = [sys.executable, str(root / "scripts" / "evaluate_baselines.py"), "--ppo", str(tmp_path / "m.zip")]
    subprocess.run(script + ["--policies", "nash", "--seeds", "0", "--max-cycles", "40", "--workers", "2",
                             "--no-figures", "--quiet", "--out", str(tmp_path / "out")], check=True, timeout=300)
    rows = list(csv.DictReader(open(tmp_path / "out" / "metrics.csv")))
    assert {r["policy"] for r in rows} == {"nash", f"ppo:{tmp_path / 'm.zip'}"}
    res = subprocess.run(script + ["--n-robots", "4", "--quiet"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and "does not match" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_metric_record_matches_what_an_episode_measures():
    from gt_tracking_harness.episodes import EpisodeSpec, run_episode
    from gt_tracking_env import EnvConfig

    row = run_episode(EpisodeSpec("straight", "seed-0", 0, 0.05, EnvConfig(max_cycles=20))).metrics
    assert list(row) == ev.CSV_COLUMNS
    assert ev.parse_row({k: str(v) for k, v in row.items()}) == row
    assert ev.value(row, "collisions_total") == sum(row[f"collisions_{k}"] for k in ("robot", "target", "obstacle", "wall"))


@pytest.mark.slow
def test_env_config_reaches_the_evaluation(tmp_path):
    run_script("--policies", "switching", "--seeds", "0", "--no-canonical", "--max-cycles", "30",
               "--params", "Ith=1e9", "--formation", "0.9", "--workers", "1", "--no-figures", "--quiet",
               "--out", str(tmp_path))
    summary = json.loads((tmp_path / "summary.json").read_text())
    env = summary["config"]["env"]
    assert env["params"]["Ith"] == 1e9 and env["formation"] == 0.9
    assert summary["policies"]["switching"]["comm_ratio"]["mean"] == 0.0  # never above Ith
    res = run_script("--params", "Ith=x", "--quiet", check=False)
    assert res.returncode == 2 and "Ith=x" in res.stderr and len(res.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_resume_never_drops_or_mixes_results(tmp_path):
    base = ["--max-cycles", "40", "--no-figures", "--workers", "1", "--out", str(tmp_path), "--quiet"]
    run_script("--policies", "nash,straight", "--seeds", "0,1", *base)
    first = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    assert len(first) == 6
    # fewer policies and seeds: every earlier row stays, verbatim, and the summary counts them all
    run_script("--policies", "straight", "--seeds", "0,2", "--resume", *base)
    rows = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    assert [r for r in first if r in rows] == first and len(rows) == 7
    summary = json.loads((tmp_path / "summary.json").read_text())["policies"]
    assert summary["nash"]["episodes"]["mean"] == 3 and summary["straight"]["episodes"]["mean"] == 4
    # another config: refused in one line, nothing touched
    before = (tmp_path / "metrics.csv").read_text()
    for changed in (["--max-cycles", "41"], ["--init-noise", "0.02"], ["--params", "K4=3"], ["--n-robots", "4"]):
        args = [a for a in base if a not in ("--max-cycles", "40")] if changed[0] == "--max-cycles" else base
        res = run_script("--policies", "straight", "--seeds", "0", "--resume", *changed, *args, check=False)
        assert res.returncode == 2 and "--resume" in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
        assert (tmp_path / "metrics.csv").read_text() == before
    # a new run into a folder holding results: refused unless --overwrite
    res = run_script("--policies", "straight", "--seeds", "0", *base, check=False)
    assert res.returncode == 2 and "--overwrite" in res.stderr
    run_script("--policies", "straight", "--seeds", "0", "--overwrite", *base)
    assert len(list(csv.DictReader(open(tmp_path / "metrics.csv")))) == 2


@pytest.mark.slow
def test_repeated_policies_refused_and_trace_names_unique(tmp_path):
    res = run_script("--policies", "nash,nash", "--out", str(tmp_path), "--quiet", check=False)
    assert res.returncode == 2 and "more than once" in res.stderr
    from gt_tracking_harness.files import trace_file

    a, b = trace_file(tmp_path, "ppo:runs/a_b.zip"), trace_file(tmp_path, "ppo:runs/a/b.zip")
    assert a != b and trace_file(tmp_path, "nash").name == "nash.npz"


@pytest.mark.slow
def test_out_problems_and_damaged_models_are_one_line_errors(tmp_path):
    file_out = tmp_path / "a_file"
    file_out.write_text("keep me")
    bad_zip = tmp_path / "bad.zip"
    import zipfile

    with zipfile.ZipFile(bad_zip, "w") as z:
        z.writestr("readme.txt", "not a model")
    for args, message in ((["--out", str(file_out)], "is a file"), (["--ppo", str(bad_zip)], "PPO zip")):
        res = run_script("--policies", "straight", "--quiet", *args, check=False)
        assert res.returncode == 2 and message in res.stderr, res.stderr
        assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert file_out.read_text() == "keep me"


def test_outputs_never_write_through_links_and_respect_the_umask(tmp_path):
    import os

    from gt_tracking_harness.files import atomic_write, check_writable_folder

    target = tmp_path / "precious"
    target.write_text("keep me")
    out = tmp_path / "out"
    out.mkdir()
    (out / ".write-test").symlink_to(target)
    (out / "summary.md").symlink_to(target)
    check_writable_folder(out)
    atomic_write(out / "summary.md", "new")
    assert target.read_text() == "keep me" and not (out / "summary.md").is_symlink()
    old = os.umask(0o022)
    try:
        atomic_write(out / "x.csv", "a")
        assert (out / "x.csv").stat().st_mode & 0o777 == 0o644
    finally:
        os.umask(old)


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry.name))
    return out


def _running(pid: int) -> bool:
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.parametrize("signal_name", ["SIGTERM", "SIGKILL"])
def test_workers_do_not_outlive_a_killed_evaluation(tmp_path, signal_name):
    import os
    import signal
    import time

    proc = subprocess.Popen([sys.executable, str(SCRIPT), "--policies", "nash,stackelberg", "--seeds", "0,1,2,3",
                             "--max-cycles", "6000", "--workers", "2", "--no-figures", "--quiet",
                             "--out", str(tmp_path)], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    kids: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while len(kids) < 3 and time.monotonic() < deadline:  # two workers and the resource tracker
            time.sleep(0.2)
            kids = _children(proc.pid)
        assert len(kids) >= 3, kids
        os.kill(proc.pid, getattr(signal, signal_name))
        proc.wait(10)
        deadline = time.monotonic() + 5
        while any(_running(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [k for k in kids if _running(k)]
    finally:
        proc.kill()
        for k in kids:
            if _running(k):
                os.kill(k, signal.SIGKILL)


def test_angular_order_reversal_by_hand():
    target = np.zeros((4, 2))
    slots = np.array([[[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]] * 4)
    pos = np.array([
        [[0.9, 0.0], [0.0, 0.9], [-0.9, 0.1]],  # own slots
        [[0.0, 0.9], [-0.9, 0.0], [0.9, 0.0]],  # rotated by one place: the same cyclic order
        [[0.0, 0.9], [0.9, 0.0], [-0.9, 0.0]],  # robots 0 and 1 swapped: order reversed
        [[0.0, 0.9], [0.9, 0.0], [-0.9, 0.0]],
    ])
    assert ev.angular_order_differs(pos, slots, target).tolist() == [False, False, True, True]
    assert ev.sustained(np.array([1, 1, 0, 1, 1, 1, 0], bool), 3).tolist() == [0, 0, 0, 1, 1, 1, 0]


@pytest.mark.slow
def test_reproduction_studies_run_and_measure(tmp_path):
    from gt_tracking_harness import reproduction as rp
    from gt_tracking_harness.execution import Runner
    from gt_tracking_env import EnvConfig

    env = EnvConfig(max_cycles=120)
    rows, summary = rp.sweep((-1e9, 8.0, 1e9), (0, 1), 0.05, env, Runner())
    by = {(e["policy"], e["Ith"]): e for e in summary}
    assert by[("switching", -1e9)]["comm_ratio"] == 1.0 and by[("switching", 1e9)]["comm_ratio"] == 0.0
    assert by[("switching", 1e9)]["comm_strict"] == pytest.approx(3 / 4)  # costs exchanged every step
    assert by[("switching", 1e9)]["i_max_mean"] == by[("nash", math.inf)]["i_max_mean"]  # never switches: Nash
    crossing = rp.threshold_for_share(summary, "comm_ratio", 0.5)
    assert crossing is not None and -1e9 < crossing < 1e9
    t = rp.separability(0, 0.0, env)
    assert len(t["dominant"]) == 120 and t["dominant"].max() <= 3 and (t["trajectory_gap"] >= 0).all()
    table = rp.readings_table(rp.readings((0,), 0.05, env, Runner()))
    assert [e["reading"] for e in table] == ["default", "leader_realised", "ties_eq23", "i1_surface"]


def test_dominant_actions_by_hand():
    from gt_tracking_harness.reproduction import dominant_robots

    # player 0: action 0 always best (dominant); player 1: best reply depends on player 0
    c = np.stack([np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([[0.0, 1.0], [1.0, 0.0]])])
    assert dominant_robots(c) == 1


@pytest.mark.slow
def test_batched_evaluation_script_gives_the_same_rows(short_run, tmp_path):
    run_script("--policies", "nash,stackelberg,switching,straight", "--seeds", "0,1", "--max-cycles", "300",
               "--batched", "--no-figures", "--out", str(tmp_path), "--quiet")

    def rows(folder):
        with open(folder / "metrics.csv") as f:
            return [{k: v for k, v in r.items() if k != "decision_time_ms"} for r in csv.DictReader(f)]

    assert rows(tmp_path) == rows(short_run)


def test_seed_lists_refuse_repeated_seeds():
    import argparse

    from gt_tracking_harness.cli import seed_list

    assert seed_list("0,2,1") == (0, 2, 1)
    with pytest.raises(argparse.ArgumentTypeError, match=r"expected distinct seeds, got '0,0,1' \(repeated: \[0\]\)"):
        seed_list("0,0,1")


@pytest.mark.slow
def test_ctrl_c_ends_a_batched_evaluation_at_once_keeping_the_finished_rows(tmp_path):
    """SIGINT to the whole process group (what Ctrl-C does) during `--batched --workers 2`: the
    script ends within seconds with exit code 130, the workers with it, and metrics.csv keeps
    every row that had finished (the quick straight-line batches), readable by --resume."""
    import os
    import signal
    import time

    # N = 8 (exhaustive, ~0.4 ms a decision): the game policies' batches take tens of seconds
    proc = subprocess.Popen([sys.executable, str(SCRIPT), "--policies", "straight,switching,nash,stackelberg",
                             "--n-robots", "8", "--scenario", "random", "--seeds", "0,1,2", "--max-cycles", "3000",
                             "--batched", "--workers", "2",
                             "--no-figures", "--quiet", "--out", str(tmp_path)], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    kids: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (tmp_path / "metrics.csv").exists():
            time.sleep(0.2)
            kids = _children(proc.pid) or kids
        assert (tmp_path / "metrics.csv").exists(), "no batch finished in time"
        os.killpg(proc.pid, signal.SIGINT)
        start = time.monotonic()
        _, err = proc.communicate(timeout=20)
        assert time.monotonic() - start < 10 and proc.returncode == 130, (proc.returncode, err)
        assert "interrupted" in err and "rerun with --resume" in err and "Traceback" not in err, err
        deadline = time.monotonic() + 5
        while any(_running(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [k for k in kids if _running(k)]
        rows = list(csv.DictReader(open(tmp_path / "metrics.csv")))
        assert rows and len(rows) < 16
    finally:
        proc.kill()
        for k in kids:
            if _running(k):
                os.kill(k, signal.SIGKILL)


_BIG_RESULTS = """
import sys
from gt_tracking_harness.execution import Runner, run_tasks

def big(k):
    return bytes(200 << 20)  # sending it takes a while: a worker is often ended mid-message

if __name__ == "__main__":
    try:
        run_tasks(big, [((k,), k) for k in range(60)], lambda k, r: print("done", k, flush=True), Runner(workers=2),
                  lambda k: ("big", [k]))
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        sys.exit(130)
"""


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.0, 0.5])
def test_an_interrupted_pool_exits_even_when_a_worker_dies_mid_result(tmp_path, delay):
    """Ctrl-C while the workers stream large results: the process exits at once. (Before, a
    worker ended while sending left the executor's thread waiting for the rest of the message
    and the interpreter waited for that thread at exit, for ever; every time of 3 here.)"""
    import os
    import signal
    import time

    script = tmp_path / "big_results.py"
    script.write_text(_BIG_RESULTS)
    proc = subprocess.Popen([sys.executable, str(script)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, start_new_session=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert proc.stdout.readline().startswith("done"), "no result came"
        time.sleep(delay)
        os.killpg(proc.pid, signal.SIGINT)
        start = time.monotonic()
        proc.wait(timeout=60)
        assert proc.returncode == 130 and time.monotonic() - start < 15, (proc.returncode, time.monotonic() - start)
    finally:
        os.killpg(proc.pid, signal.SIGKILL) if proc.poll() is None else None


def _square_unless_two(x):
    if x == 2:
        raise ValueError("two is refused\nsecond line")
    return x * x


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failing_run_loses_only_its_own_results(workers):
    """`run_tasks` (the evaluation's pool): the task that raises is reported with its policy and
    seeds, in one line each; every other task finishes and is reported first."""
    from gt_tracking_harness.execution import EpisodesFailed, Runner, run_tasks

    done = {}
    tasks = [((x,), x) for x in range(5)]
    with pytest.raises(EpisodesFailed) as err:
        run_tasks(_square_unless_two, tasks, done.__setitem__, Runner(workers=workers), lambda key: (f"p{key}", [key]))
    assert done == {0: 0, 1: 1, 3: 9, 4: 16}
    assert str(err.value) == ("1 of 5 runs failed (the others' rows are kept): policy 'p2', seeds [2]: "
                              "ValueError: two is refused")


@pytest.mark.slow
def test_overflowing_weights_fail_in_one_line_naming_the_policies(tmp_path):
    res = run_script("--policies", "straight,switching", "--seeds", "0", "--max-cycles", "30",
                     "--params", "K1=1e308,K2=1e308", "--batched", "--workers", "2", "--no-figures", "--quiet",
                     "--out", str(tmp_path), check=False)
    assert res.returncode == 1 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert "policy 'straight'" in res.stderr and "policy 'switching'" in res.stderr and "not finite" in res.stderr


def test_an_output_that_is_a_folder_is_refused_before_anything_runs(tmp_path):
    from gt_tracking_harness.evaluation import EvaluationConfig, ResultSetError, output_files, run_evaluation

    cfg = EvaluationConfig(out=tmp_path, policies=("straight",), seeds=(0,), gif=True, progress=False)
    gif = [p for p in output_files(cfg) if p.suffix == ".gif"][0]
    gif.mkdir(parents=True)
    with pytest.raises(ResultSetError, match=r"episode_straight\.gif' is a folder"):
        run_evaluation(cfg)
    assert not (tmp_path / "metrics.csv").exists()
