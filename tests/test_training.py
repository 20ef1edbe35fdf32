"""scripts/train_ppo.py and gt_tracking_harness.training, at tiny budgets (skipped without the train extra)."""

import csv
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytestmark = pytest.mark.slow  # training runs and script subprocesses

import gt_tracking_env  # noqa: E402
from baselines.learned import LearnedPolicy  # noqa: E402
from gt_tracking_harness import training  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "train_ppo.py"
train_ppo = importlib.import_module("gt_tracking_harness.commands.train_ppo")

TINY = ["--n-envs", "2", "--n-steps", "64", "--batch-size", "128", "--n-epochs", "2", "--max-cycles", "200",
        "--eval-every", "1000", "--eval-max-cycles", "40", "--checkpoint-every", "500", "--no-progress",
        "--no-tensorboard", "--references", "none"]


def train(out: Path, *extra: str) -> None:
    assert train_ppo.main(["--out", str(out), *TINY, *extra]) == 0


def params(path: Path) -> dict:
    from stable_baselines3 import PPO

    return {k: v.numpy() for k, v in PPO.load(path, device="cpu").policy.state_dict().items()}


def test_training_run_writes_a_model_that_acts(tmp_path):
    out = tmp_path / "run"
    train(out, "--total-timesteps", "2000")
    for name in ("args.json", "model.zip", "evaluations.csv", "learning_curve.png", "run.json"):
        assert (out / name).is_file(), name
    run = json.loads((out / "run.json").read_text())
    assert run["timesteps"] >= 2000 and run["resumed_from"] == 0
    rows = list(csv.DictReader(open(out / "evaluations.csv")))
    assert [float(r["timesteps"]) for r in rows][0] == 0 and float(rows[-1]["timesteps"]) == run["timesteps"]
    assert all(np.isfinite(float(r["i_max_mean"])) for r in rows)

    from baselines.policies import Policy, make_policy

    policy = make_policy(f"ppo:{out / 'model.zip'}")
    assert isinstance(policy, LearnedPolicy) and isinstance(policy, Policy)
    env = gt_tracking_env.parallel_env(max_cycles=30)
    obs, _ = env.reset(seed=1)
    while env.agents:
        actions = policy.act(obs, env)
        assert set(actions) == set(env.possible_agents) and set(actions.values()) <= {0, 1, 2}
        obs, *_ = env.step(actions)

    res = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "evaluate_baselines.py"), "--ppo", str(out / "model.zip"),
         "--policies", "straight", "--seeds", "0", "--max-cycles", "30", "--workers", "1", "--no-figures",
         "--quiet", "--out", str(tmp_path / "eval")], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    policies = {r["policy"] for r in csv.DictReader(open(tmp_path / "eval" / "metrics.csv"))}
    assert policies == {"straight", f"ppo:{out / 'model.zip'}"}


def test_same_seed_same_parameters_and_other_seed_differs(tmp_path):
    train(tmp_path / "a", "--total-timesteps", "1500", "--seed", "3")
    train(tmp_path / "b", "--total-timesteps", "1500", "--seed", "3", "--n-workers", "2")
    train(tmp_path / "c", "--total-timesteps", "1500", "--seed", "4")
    a, b, c = (params(tmp_path / k / "model.zip") for k in "abc")
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])  # in-process and 2 workers alike
    assert any(not np.array_equal(a[k], c[k]) for k in a)


def test_resume_continues_the_step_count(tmp_path):
    out = tmp_path / "run"
    train(out, "--total-timesteps", "1000")
    first = json.loads((out / "run.json").read_text())["timesteps"]
    # an interrupted run: only checkpoints are left
    (out / "model.zip").unlink()
    kept = training.latest_checkpoint(out)
    assert kept is not None and int(kept.stem.split("_")[1]) == first
    assert train_ppo.main(["--out", str(out), "--resume", "--total-timesteps", "2000"]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["resumed_from"] == first and run["timesteps"] >= 2000
    args = json.loads((out / "args.json").read_text())
    assert args["n_steps"] == 64 and args["total_timesteps"] == 2000  # saved args, updated by the new ones
    steps = [float(r["timesteps"]) for r in csv.DictReader(open(out / "evaluations.csv"))]
    assert steps == sorted(set(steps)) and steps[-1] == run["timesteps"]
    assert len(list((out / training.CHECKPOINTS).glob("*.zip"))) <= 2


def test_truncation_reaches_sb3_as_truncation(tmp_path):
    from stable_baselines3 import PPO
    from gt_tracking_harness.training import without_log_folder
    from stable_baselines3.common.callbacks import BaseCallback

    class Spy(BaseCallback):
        def __init__(self):
            super().__init__()
            self.done_infos = []

        def _on_step(self):
            for done, info in zip(self.locals["dones"], self.locals["infos"]):
                if done:
                    self.done_infos.append(info)
            return True

    venv = training.make_vec_env(gt_tracking_env.EnvConfig(max_cycles=25), n_envs=2, n_workers=2)
    model = without_log_folder(PPO("MlpPolicy", venv, n_steps=50, batch_size=100, n_epochs=1, device="cpu", seed=0))
    spy = Spy()
    model.learn(300, callback=spy)
    venv.close()
    assert len(spy.done_infos) == 2 * 6  # truncated at steps 25 and 50, all 6 slots
    assert all(i["TimeLimit.truncated"] is True and i["terminal_observation"].shape == (29,) for i in spy.done_infos)
    assert all("episode" in i for i in spy.done_infos)  # VecMonitor saw the episodes


@pytest.mark.parametrize("argv, message", [
    (["--scenario", "maze"], "invalid choice: 'maze'"),
    (["--n-envs", "0"], "expected a positive integer"),
    (["--n-workers", "9"], "--n-workers must be at most --n-envs"),
    (["--batch-size", "100000"], "exceeds a rollout"),
    (["--gamma", "1.5"], "--gamma must be in (0, 1]"),
    (["--net-arch", "64,x"], "--net-arch"),
    (["--n-robots", "70"], "--n-robots must be in 1..64"),
    (["--resume"], "no run to resume"),
    (["--colour", "red"], "unrecognized arguments"),
])
def test_bad_arguments_fail_in_one_line(tmp_path, argv, message):
    res = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path / "x"), *argv],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert message in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


def test_refuses_to_overwrite_a_run(tmp_path):
    out = tmp_path / "run"
    train(out, "--total-timesteps", "500")
    with pytest.raises(SystemExit) as err:
        train(out, "--total-timesteps", "500")
    assert err.value.code == 2


def test_shipped_model_fits_the_env_and_acts():
    policy = LearnedPolicy.load(ROOT / "baselines" / "models" / "ppo_n3.zip")
    env = gt_tracking_env.parallel_env(max_cycles=20)
    obs, _ = env.reset(seed=0)
    while env.agents:
        actions = policy.act(obs, env)  # raises if the observation layout no longer matches
        obs, *_ = env.step(actions)
    args = json.loads((ROOT / "baselines" / "models" / "ppo_n3.args.json").read_text())
    assert {k: args[k] for k in ("n_robots", "scenario", "seed")} == {"n_robots": 3, "scenario": "random", "seed": 0}


def test_resume_with_another_n_fails_in_one_line(tmp_path, capsys):
    out = tmp_path / "run"
    train(out, "--total-timesteps", "500")
    capsys.readouterr()
    with pytest.raises(SystemExit) as err:
        train_ppo.main(["--out", str(out), "--resume", "--n-robots", "4", "--total-timesteps", "1000"])
    assert err.value.code == 2
    message = capsys.readouterr().err.strip()
    assert "cannot resume" in message and len(message.splitlines()) == 1, message


def saved_data(path: Path) -> dict:
    import zipfile

    with zipfile.ZipFile(path) as z:
        return json.loads(z.read("data"))


def test_resume_applies_what_can_change_and_refuses_what_cannot(tmp_path, capsys):
    out = tmp_path / "run"
    train(out, "--total-timesteps", "500")
    capsys.readouterr()
    for flag, value in (("--n-steps", "32"), ("--net-arch", "32,32"), ("--n-envs", "3"), ("--n-robots", "4")):
        with pytest.raises(SystemExit) as err:
            train_ppo.main(["--out", str(out), "--resume", flag, value, "--total-timesteps", "1000"])
        assert err.value.code == 2
        message = capsys.readouterr().err.strip()
        assert "cannot resume with another" in message and flag.lstrip("-").replace("-", "_") in message
        assert len(message.splitlines()) == 1
    assert train_ppo.main(["--out", str(out), "--resume", "--learning-rate", "1e-4", "--gamma", "0.9",
                           "--total-timesteps", "1000"]) == 0
    printed = capsys.readouterr().out
    assert "learning_rate 0.0003 -> 0.0001" in printed and "gamma 0.98 -> 0.9" in printed
    data = saved_data(out / "model.zip")
    assert data["learning_rate"] == 1e-4 and data["gamma"] == 0.9  # trained with the new values
    assert json.loads((out / "args.json").read_text())["learning_rate"] == 1e-4


def test_new_run_moves_the_records_of_a_run_killed_before_its_first_checkpoint_aside(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "evaluations.csv").write_text("timesteps,i_max_mean\n0,999.0\n")
    train(out, "--total-timesteps", "300")
    rows = list(csv.DictReader(open(out / "evaluations.csv")))
    assert all(float(r["i_max_mean"]) != 999.0 for r in rows) and "formation_error_mean" in rows[0]
    kept = out / "killed-before-checkpoint-0" / "evaluations.csv"
    assert kept.read_text() == "timesteps,i_max_mean\n0,999.0\n"  # nothing a user made is lost


def test_resume_falls_back_from_a_damaged_checkpoint(tmp_path, capsys):
    out = tmp_path / "run"
    train(out, "--total-timesteps", "1200")  # checkpoints every 500: two kept
    kept = sorted((out / training.CHECKPOINTS).glob("*.zip"))
    assert len(kept) == 2
    kept[-1].write_bytes(kept[-1].read_bytes()[:2000])  # truncated newest
    (out / "model.zip").unlink()
    capsys.readouterr()
    assert train_ppo.main(["--out", str(out), "--resume", "--total-timesteps", "2000"]) == 0
    err = capsys.readouterr().err
    assert f"checkpoint {kept[-1]} is damaged" in err and kept[0].name in err
    assert json.loads((out / "run.json").read_text())["resumed_from"] == int(kept[0].stem.split("_")[1])


@pytest.mark.parametrize("content, message", [
    ('{"out": "x", "seed"', "not a readable args.json"),
    ('{"colour": 1}', "unknown keys ['colour']"),
])
def test_damaged_args_json_is_a_one_line_error(tmp_path, content, message):
    out = tmp_path / "run"
    train(out, "--total-timesteps", "300")
    (out / "args.json").write_text(content)
    res = subprocess.run([sys.executable, str(SCRIPT), "--out", str(out), "--resume"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2 and message in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


@pytest.mark.parametrize("kind", ["file", "unwritable"])
def test_out_that_is_a_file_or_unwritable_is_a_one_line_error(tmp_path, kind):
    out = tmp_path / "a_file" if kind == "file" else Path("/proc/forbidden/run")
    if kind == "file":
        out.write_text("keep me")
    res = subprocess.run([sys.executable, str(SCRIPT), "--out", str(out), *TINY, "--total-timesteps", "200"],
                         capture_output=True, text=True, timeout=120)
    message = "is a file, not a folder" if kind == "file" else "cannot be written"
    assert res.returncode == 2 and message in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    if kind == "file":
        assert out.read_text() == "keep me"


def test_ctrl_c_ends_training_in_one_line_and_it_resumes(tmp_path, monkeypatch, capsys):
    """KeyboardInterrupt (Ctrl-C) at the second paper-scenario evaluation: exit 130, one line
    naming the checkpoint to resume from, and --resume goes on from it."""
    from gt_tracking_harness import run_records

    original, calls = run_records.evaluate_policy, []

    def interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return original(*args, **kwargs)

    monkeypatch.setattr(run_records, "evaluate_policy", interrupted)
    out = tmp_path / "run"
    assert train_ppo.main(["--out", str(out), *TINY, "--total-timesteps", "3000"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    kept = training.latest_checkpoint(out)
    assert kept is not None and err[-1] == (f"train_ppo.py: interrupted; rerun with --resume to continue "
                                            f"{str(out)!r} from {kept.name}")
    monkeypatch.undo()
    assert train_ppo.main(["--out", str(out), "--resume"]) == 0
    assert json.loads((out / "run.json").read_text())["resumed_from"] == int(kept.stem.split("_")[1])


def test_a_run_without_tensorboard_leaves_no_folder_in_the_temp_folder(tmp_path):
    """SB3 without a logger of its own makes an empty SB3-<date> folder in the system's temp
    folder at every `learn`; a run with --no-tensorboard (or without tensorboard) must not."""
    import tempfile

    before = set(Path(tempfile.gettempdir()).glob("SB3-*"))
    train(tmp_path / "run", "--total-timesteps", "300", "--no-tensorboard")
    assert set(Path(tempfile.gettempdir()).glob("SB3-*")) == before
