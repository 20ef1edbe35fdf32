"""The actor file, scripts/train_imitation.py and scripts/train_mappo.py at tiny budgets."""

import csv
import dataclasses
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import gt_tracking_env  # noqa: E402
from baselines.actor import ActorPolicy, load_actor, make_actor, save_actor  # noqa: E402
from baselines.policies import make_policy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def load_script(name: str):
    return importlib.import_module(f"gt_tracking_harness.commands.{name}")


imitation = load_script("train_imitation")
mappo = load_script("train_mappo")

TINY_IMITATION = ["--n-envs", "4", "--round-steps", "60", "--n-epochs", "2", "--batch-size", "256",
                  "--eval-episodes", "2", "--eval-max-cycles", "40", "--net-arch", "32,32", "--no-progress"]
TINY_MAPPO = ["--n-envs", "4", "--n-steps", "32", "--batch-size", "128", "--n-epochs", "2", "--eval-every", "300",
              "--eval-episodes", "2", "--eval-max-cycles", "40", "--critic-warmup", "200", "--net-arch", "32,32",
              "--max-cycles", "50", "--no-progress"]


def assert_one_line_error(script: str, argv: list[str], message: str) -> None:
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / script), *argv], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2
    assert message in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


def weights(path: Path) -> dict:
    return {k: v.numpy() for k, v in load_actor(path)[0].state_dict().items()}


# --- the actor file ----------------------------------------------------------------------------


def test_actor_file_round_trip_and_policy_acts(tmp_path):
    env = gt_tracking_env.parallel_env(max_cycles=20)
    obs, _ = env.reset(seed=3)
    size = env.observation_space(env.possible_agents[0]).shape[0]
    actor = make_actor(size, (16,))
    path = save_actor(tmp_path / "a.pt", actor, (16,), {"note": "test"})
    loaded, data = load_actor(path)
    assert data["meta"] == {"note": "test"} and data["hidden"] == [16]
    x = torch.from_numpy(np.stack(list(obs.values())))
    assert torch.equal(actor(x), loaded(x))
    policy = make_policy(f"actor:{path}")
    assert isinstance(policy, ActorPolicy)
    while env.agents:
        actions = policy.act(obs, env)
        expected = loaded(torch.from_numpy(np.stack([obs[a] for a in env.possible_agents]))).argmax(-1).tolist()
        assert [actions[a] for a in env.possible_agents] == expected
        obs, *_ = env.step(actions)


@pytest.mark.parametrize("content, message", [
    (None, "does not exist"),
    (b"not a torch file", "is not an actor file we can load"),
    ({"format": "other"}, "format is not"),
    ({"format": "gt-tracking-actor/1", "observation_size": 4, "n_actions": 3, "hidden": [8],
      "state_dict": {"0.weight": torch.zeros(8, 5)}}, "is not an actor file we can load"),
])
def test_bad_actor_files_are_one_clear_error(tmp_path, content, message):
    path = tmp_path / "a.pt"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        torch.save(content, path)
    with pytest.raises(ValueError, match=message):
        make_policy(f"actor:{path}")


def test_actor_for_another_n_is_refused_by_the_env(tmp_path):
    path = save_actor(tmp_path / "a.pt", make_actor(7, (8,)), (8,), {})
    env = gt_tracking_env.parallel_env(max_cycles=5)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="does not match the env's"):
        make_policy(f"actor:{path}").act(obs, env)


def test_an_ensemble_acts_by_the_mean_of_its_members_logits(tmp_path):
    """Three actors of two hidden layers joined by ensemble_actors.py: one actor file whose
    logits are the members' mean (the block-diagonal layers keep each member's tanh intact),
    acting through make_policy, its meta naming the members and summing their cost."""
    ensemble = load_script("ensemble_actors")
    env = gt_tracking_env.parallel_env(max_cycles=20)
    obs, _ = env.reset(seed=3)
    size = env.observation_space(env.possible_agents[0]).shape[0]
    paths = []
    for k in range(3):
        torch.manual_seed(k)
        paths.append(str(save_actor(tmp_path / f"m{k}.pt", make_actor(size, (8, 5)), (8, 5),
                                    {"n_robots": 3, "teacher": "switching", "timesteps": 10 * (k + 1),
                                     "wall_time_s": 1.5})))
    out = tmp_path / "ens.pt"
    assert ensemble.main([*paths, "--out", str(out)]) == 0
    joined, data = load_actor(out)
    assert data["hidden"] == [24, 15]
    assert data["meta"] == {"script": "ensemble_actors.py", "members": paths, "n_robots": 3, "teacher": "switching",
                            "timesteps": 60.0, "wall_time_s": 4.5}
    x = torch.from_numpy(np.stack(list(obs.values())))
    x = torch.cat([x, 3 * torch.randn(64, size)])  # also far from the data: the tanh layers saturate
    mean = sum(load_actor(p)[0](x) for p in paths) / 3
    with torch.no_grad():
        assert torch.allclose(joined(x), mean, atol=1e-6, rtol=0)
    policy = make_policy(f"actor:{out}")
    actions = policy.act(obs, env)
    assert [actions[a] for a in env.possible_agents] == mean[:3].argmax(-1).tolist()


@pytest.mark.parametrize("members, meta, message", [
    ([(8, 5), (8, 4)], {}, "the same layer sizes"),
    ([(8,)], {}, "two or more actor files"),
    ([(8,), (8,)], {"n_robots": 5}, "the members must be trained for the same team"),
])
def test_an_ensemble_of_members_that_differ_is_one_line(tmp_path, members, meta, message):
    paths = [str(save_actor(tmp_path / f"m{k}.pt", make_actor(20, h), h, {"n_robots": 3, **(meta if k else {})}))
             for k, h in enumerate(members)]
    assert_one_line_error("ensemble_actors.py", [*paths, "--out", str(tmp_path / "e.pt")], message)


def test_an_ensemble_never_replaces_a_file_unasked(tmp_path):
    paths = [str(save_actor(tmp_path / f"m{k}.pt", make_actor(20, (8,)), (8,), {})) for k in range(2)]
    kept = tmp_path / "kept.pt"
    kept.write_bytes(b"the user's")
    assert_one_line_error("ensemble_actors.py", [*paths, "--out", str(kept)], "pass --overwrite")
    assert_one_line_error("ensemble_actors.py", [*paths, "--out", paths[0], "--overwrite"], "is one of the members")
    assert kept.read_bytes() == b"the user's"


def test_an_ensemble_whose_out_cannot_be_written_is_one_line(tmp_path):
    """/sys refuses new folders even to root (a read-only folder would not stop root here)."""
    if not Path("/sys/kernel").is_dir():
        pytest.skip("no /sys/kernel here")
    paths = [str(save_actor(tmp_path / f"m{k}.pt", make_actor(20, (8,)), (8,), {})) for k in range(2)]
    out = "/sys/kernel/gt-tracking-run/e.pt"
    assert_one_line_error("ensemble_actors.py", [*paths, "--out", out], f"--out {out!r} cannot be written")


def test_running_norm_matches_numpy_on_the_concatenation():
    rng = np.random.default_rng(0)
    norm = mappo.RunningNorm(3)
    parts = [rng.normal(2.0, 3.0, (n, 3)) for n in (5, 40, 1)]
    for p in parts:
        norm.update(p)
    whole = np.concatenate(parts)
    assert np.allclose(norm.mean, whole.mean(axis=0), atol=1e-4)
    assert np.allclose(norm.var, whole.var(axis=0), rtol=1e-3)


def test_critic_inputs_join_the_state_to_each_robots_observation():
    obs = np.arange(2 * 3 * 4, dtype=np.float32).reshape(2, 3, 4)
    state = np.arange(10, dtype=np.float32).reshape(2, 5)
    joined = mappo.critic_inputs(obs, state)
    assert joined.shape == (2, 3, 9)
    assert np.array_equal(joined[1, 2], np.concatenate([state[1], obs[1, 2]]))
    assert mappo.critic_inputs(obs, None) is obs


# --- train_imitation.py --------------------------------------------------------------------------


@pytest.mark.slow
def test_imitation_run_is_reproducible_and_resumes(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert imitation.main(["--out", str(a), "--rounds", "2", *TINY_IMITATION]) == 0
    for name in ("args.json", "actor.pt", "actor_last.pt", "checkpoint.pt", "evaluations.csv", "learning_curve.png",
                 "run.json", "data/round_000.npz", "data/round_001.npz"):
        assert (a / name).is_file(), name
    rows = list(csv.DictReader(open(a / "evaluations.csv")))
    assert [int(float(r["round"])) for r in rows] == [0, 1]
    samples = [int(float(r["samples"])) for r in rows]
    assert samples == [4 * 60 * 3, 2 * 4 * 60 * 3]
    # one run in two parts gives the same actor as in one go
    assert imitation.main(["--out", str(b), "--rounds", "1", *TINY_IMITATION]) == 0
    assert imitation.main(["--out", str(b), "--resume", "--rounds", "2", "--no-progress"]) == 0
    wa, wb = weights(a / "actor_last.pt"), weights(b / "actor_last.pt")
    assert all(np.array_equal(wa[k], wb[k]) for k in wa)
    data = np.load(a / "data/round_001.npz")
    assert data["observations"].dtype == np.float32 and set(np.unique(data["labels"])) <= {0, 1, 2}
    run = json.loads((a / "run.json").read_text())
    assert run["best_round"] in (0, 1) and run["teacher_validation"]["i_max_mean"] > 0
    assert run["cpu"] and run["torch"] == torch.__version__  # a bit-for-bit rerun needs the same kind of CPU
    assert tensorboard_scalars(a, "eval/i_max_mean") == [(4 * 60 * 3, float(rows[0]["i_max_mean"])),
                                                         (2 * 4 * 60 * 3, float(rows[1]["i_max_mean"]))]


def tensorboard_scalars(out, tag):
    """(step, value) of `tag` in a run folder's TensorBoard logs, in step order."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(out / "tensorboard"))
    events.Reload()
    return sorted((e.step, pytest.approx(e.value, rel=1e-6)) for e in events.Scalars(tag))


@pytest.mark.slow
def test_imitation_labels_are_the_teachers_decisions(tmp_path):
    """Round 0 with no perturbation drives the worlds with the teacher: every label is the action taken."""
    out = tmp_path / "r"
    assert imitation.main(["--out", str(out), "--rounds", "1", "--perturb", "0", *TINY_IMITATION]) == 0
    data = np.load(out / "data/round_000.npz")
    batch = gt_tracking_env.batched_env(4, **imitation.TRAIN_ENV.kwargs())
    from baselines.batch import BatchPolicy
    from gt_tracking_harness.learning import train_seed

    obs, _ = batch.reset(seed=train_seed(0, 0, 4))
    teacher = BatchPolicy(imitation.Args().teacher, 4)
    for t in range(60):
        labels = teacher.act(obs, batch)
        assert np.array_equal(data["labels"][t * 12:(t + 1) * 12], labels.ravel())
        assert np.array_equal(data["observations"][t * 12:(t + 1) * 12], obs.reshape(12, -1))
        obs, *_ = batch.step(labels)


@pytest.mark.parametrize("argv, message", [
    (["--perturb", "1.5"], "--perturb must be in [0, 1]"),
    (["--teacher", "ppo:baselines/models/ppo_n3.zip"], "--teacher must be a controller"),
    (["--teacher", "fancy"], "unknown policy 'fancy'"),
    (["--net-arch", "8,x"], "hidden layer sizes"),
    (["--rounds", "0"], "--rounds must be >= 1"),
    (["--resume"], "no run to resume"),
    (["--team-sizes", "3,5"], "needs --observe-robots k"),
    (["--team-sizes", "3,0", "--observe-robots", "2"], "distinct sizes >= 1"),
    (["--team-sizes", "3,3", "--observe-robots", "2"], "distinct"),
])
def test_imitation_bad_arguments_fail_in_one_line(tmp_path, argv, message):
    assert_one_line_error("train_imitation.py", ["--out", str(tmp_path / "x"), *argv], message)


@pytest.mark.slow
def test_imitation_resume_refuses_another_teacher_and_a_finished_run(tmp_path, capsys):
    out = tmp_path / "r"
    assert imitation.main(["--out", str(out), "--rounds", "1", *TINY_IMITATION]) == 0
    for argv, message in ((["--teacher", "nash"], "cannot resume with another teacher"),
                          (["--n-envs", "8"], "cannot resume with another n_envs"),
                          ([], "the run already has 1 rounds"), ):
        with pytest.raises(SystemExit):
            imitation.main(["--out", str(out), "--resume", *argv])
        assert message in capsys.readouterr().err
    with pytest.raises(SystemExit):
        imitation.main(["--out", str(out), "--rounds", "1", *TINY_IMITATION])
    assert "already holds a run" in capsys.readouterr().err


@pytest.mark.slow
def test_one_actor_over_several_team_sizes(tmp_path, capsys):
    """--team-sizes: each round holds every size's worlds (the labels each size's teacher's), the
    validation is each size's and their mean, and the actor acts at sizes it never saw; a resume
    cannot change the sizes."""
    from baselines.batch import BatchPolicy
    from gt_tracking_harness.learning import train_seed
    from gt_tracking_harness.run_records import evaluate_policy
    from gt_tracking_env import EnvConfig

    out = tmp_path / "mix"
    mix = ["--team-sizes", "3,5", "--observe-robots", "2", "--perturb", "0"]
    assert imitation.main(["--out", str(out), "--rounds", "1", *mix, *TINY_IMITATION]) == 0
    data = np.load(out / "data/round_000.npz")
    assert len(data["labels"]) == 4 * 60 * (3 + 5)
    # the 5-robot part: round 0 of the second size, its own seed and teacher
    env5 = imitation.TRAIN_ENV.replace(n_robots=5, observe_robots=2)
    batch = gt_tracking_env.batched_env(4, **env5.kwargs())
    obs, _ = batch.reset(seed=train_seed(0, 1, 4))
    teacher = BatchPolicy("switching", 4)
    first = 4 * 60 * 3
    for t in range(3):
        labels = teacher.act(obs, batch)
        assert np.array_equal(data["labels"][first + t * 20:first + (t + 1) * 20], labels.ravel())
        obs, *_ = batch.step(labels)
    row = next(csv.DictReader(open(out / "evaluations.csv")))
    assert float(row["i_max_mean"]) == pytest.approx((float(row["n3/i_max_mean"]) + float(row["n5/i_max_mean"])) / 2)
    meta = load_actor(out / "actor.pt")[1]["meta"]
    assert meta["n_robots"] is None and meta["team_sizes"] == [3, 5]
    unseen = evaluate_policy(f"actor:{out / 'actor.pt'}", EnvConfig(scenario="random", n_robots=9, max_cycles=20,
                                                                     observe_robots=2), range(1), canonical=False)
    assert unseen["i_max_mean"] > 0
    with pytest.raises(SystemExit):
        imitation.main(["--out", str(out), "--resume", "--rounds", "2", "--team-sizes", "3,8"])
    assert "cannot resume with another team_sizes" in capsys.readouterr().err


# --- train_mappo.py -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def start_actor(tmp_path_factory):
    out = tmp_path_factory.mktemp("imitation")
    assert imitation.main(["--out", str(out), "--rounds", "1", *TINY_IMITATION]) == 0
    return out / "actor.pt"


@pytest.mark.slow
@pytest.mark.parametrize("critic", ["central", "local"])
def test_mappo_run_is_reproducible_and_resumes(tmp_path, start_actor, critic):
    a, b = tmp_path / "a", tmp_path / "b"
    common = ["--init", str(start_actor), "--critic", critic, "--kl-coef", "0.5", *TINY_MAPPO]
    assert mappo.main(["--out", str(a), "--total-timesteps", "1000", *common]) == 0
    for name in ("args.json", "actor.pt", "actor_last.pt", "checkpoint.pt", "evaluations.csv", "learning_curve.png",
                 "run.json"):
        assert (a / name).is_file(), name
    rows = list(csv.DictReader(open(a / "evaluations.csv")))
    steps = [int(float(r["timesteps"])) for r in rows]
    assert steps[0] == 0 and steps[-1] == json.loads((a / "run.json").read_text())["timesteps"] >= 1000
    start, last = weights(start_actor), weights(a / "actor_last.pt")
    assert any(not np.array_equal(start[k], last[k]) for k in start)  # the actor learned past the warm-up
    assert mappo.main(["--out", str(b), "--total-timesteps", "1000", *common]) == 0
    wb = weights(b / "actor_last.pt")
    assert all(np.array_equal(last[k], wb[k]) for k in last)
    assert mappo.main(["--out", str(a), "--resume", "--total-timesteps", "1600", "--no-progress"]) == 0
    rows = list(csv.DictReader(open(a / "evaluations.csv")))
    assert int(float(rows[-1]["timesteps"])) >= 1600 and len(rows) > len(steps)


def _interrupt_at_call(monkeypatch, module, name, k):
    """`module.name` raising KeyboardInterrupt (as Ctrl-C would) at its k-th call."""
    original, calls = getattr(module, name), []

    def wrapped(*args, **kwargs):
        calls.append(1)
        if len(calls) == k:
            raise KeyboardInterrupt
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapped)


def _evaluations(path):
    rows = list(csv.DictReader(open(path)))
    return [{k: v for k, v in r.items() if k not in ("wall_time_s", "eval_seconds")} for r in rows]


@pytest.mark.slow
@pytest.mark.parametrize("critic", ["central", "local"])
def test_an_interrupted_mappo_run_resumed_is_the_uninterrupted_run(tmp_path, start_actor, critic, monkeypatch, capsys):
    """Ctrl-C, then --resume: the same weights and validations, bit for bit, as a run never
    interrupted (the checkpoint holds the worlds and the action sampler's state)."""
    import gt_tracking_harness.run_records

    a, b = tmp_path / "a", tmp_path / "b"
    common = ["--init", str(start_actor), "--critic", critic, "--kl-coef", "0.5", "--total-timesteps", "1600", *TINY_MAPPO]
    assert mappo.main(["--out", str(a), *common]) == 0
    # validations: 2 references, then after 0, 384, 768 steps; the 6th (after 1,152) is interrupted
    _interrupt_at_call(monkeypatch, gt_tracking_harness.run_records, "evaluate_policy", 6)
    assert mappo.main(["--out", str(b), *common]) == 130
    assert "interrupted; rerun with --resume" in capsys.readouterr().err
    monkeypatch.undo()
    assert mappo.main(["--out", str(b), "--resume", "--no-progress"]) == 0
    wa, wb = weights(a / "actor_last.pt"), weights(b / "actor_last.pt")
    assert all(np.array_equal(wa[k], wb[k]) for k in wa)
    assert _evaluations(a / "evaluations.csv") == _evaluations(b / "evaluations.csv")


@pytest.mark.slow
def test_ctrl_c_while_the_records_are_written_finishes_them_first(tmp_path, monkeypatch, capsys):
    """SIGINT arriving while the learning curve is drawn: the round's records and checkpoint are
    written whole, then the run ends in one line (exit 130), resumable."""
    import os
    import signal

    from gt_tracking_harness import figures

    original = figures.learning_curve

    def interrupted_while_drawing(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)
        return original(*args, **kwargs)

    monkeypatch.setattr(figures, "learning_curve", interrupted_while_drawing)
    out = tmp_path / "r"
    assert imitation.main(["--out", str(out), "--rounds", "2", *TINY_IMITATION]) == 130
    err = capsys.readouterr().err.strip()
    assert err.endswith("interrupted; rerun with --resume to continue " + repr(str(out)) + " from its last checkpoint")
    assert (out / "learning_curve.png").stat().st_size > 1000 and (out / "checkpoint.pt").is_file()
    assert len(list(csv.DictReader(open(out / "evaluations.csv")))) == 1
    monkeypatch.undo()
    assert imitation.main(["--out", str(out), "--resume", "--no-progress"]) == 0
    assert len(list(csv.DictReader(open(out / "evaluations.csv")))) == 2


@pytest.mark.slow
def test_mappo_warmup_leaves_the_actor_alone(tmp_path, start_actor):
    out = tmp_path / "w"
    assert mappo.main(["--out", str(out), "--init", str(start_actor), *TINY_MAPPO, "--critic-warmup", "100000",
                       "--total-timesteps", "800"]) == 0
    start, last = weights(start_actor), weights(out / "actor_last.pt")
    assert all(np.array_equal(start[k], last[k]) for k in start)


@pytest.mark.parametrize("argv, message", [
    (["--critic", "global"], "invalid choice: 'global'"),
    ([], "--kl-coef 0.1 needs --init"),
    (["--kl-coef", "0", "--reward", "sum"], "invalid choice: 'sum'"),
    (["--init", "missing.pt"], "--init 'missing.pt' does not exist"),
    (["--kl-coef", "0", "--gamma", "0"], "--gamma must be in (0, 1]"),
    (["--kl-coef", "0", "--batch-size", "10000000"], "exceeds a rollout"),
    (["--resume"], "no run to resume"),
])
def test_mappo_bad_arguments_fail_in_one_line(tmp_path, argv, message):
    assert_one_line_error("train_mappo.py", ["--out", str(tmp_path / "x"), *argv], message)


def test_mappo_init_for_another_n_is_refused(tmp_path):
    path = save_actor(tmp_path / "a.pt", make_actor(7, (8,)), (8,), {})
    assert_one_line_error("train_mappo.py", ["--out", str(tmp_path / "x"), "--init", str(path)],
                          "takes observations of size 7")


# --- the ablation table ----------------------------------------------------------------------------


def test_parse_method_reads_actors_zips_and_controllers():
    from gt_tracking_harness.ablation import parse_method

    m = parse_method("DAgger=a/actor.pt, b/actor.pt")
    assert m.label == "DAgger" and m.policies == ("actor:a/actor.pt", "actor:b/actor.pt")
    assert parse_method("ref=baselines/models/ppo_n3.zip,nash").policies == ("ppo:baselines/models/ppo_n3.zip", "nash")
    for bad in ("noequals", "=x.pt", "label="):
        with pytest.raises(ValueError, match="expected LABEL=PATH"):
            parse_method(bad)


@pytest.mark.slow
def test_ablation_rows_are_the_evaluation_rows_averaged_over_seeds(tmp_path):
    from gt_tracking_harness.ablation import Method, evaluate_methods, table_markdown
    from gt_tracking_harness.episodes import EpisodeSpec, run_episode
    from gt_tracking_harness.execution import Runner
    from gt_tracking_env import EnvConfig

    env = gt_tracking_env.parallel_env()
    size = env.observation_space(env.possible_agents[0]).shape[0]
    paths = []
    for k in range(2):
        torch.manual_seed(k)
        paths.append(save_actor(tmp_path / f"a{k}.pt", make_actor(size, (8,)), (8,),
                                {"timesteps": 1000 * (k + 1), "wall_time_s": 60.0 * (k + 1)}))
    cfg = EnvConfig(max_cycles=60)
    rows = evaluate_methods([Method("nash", ("nash",)), Method("tiny", tuple(f"actor:{p}" for p in paths))], cfg,
                            seeds=(0, 1), runner=Runner())
    assert rows[0]["episodes"] == 3 and "agent_steps" not in rows[0]
    assert rows[1]["agent_steps"] == 1500 and rows[1]["wall_time_s"] == 90
    per_seed = []
    for p in paths:
        specs = [EpisodeSpec(f"actor:{p}", "canonical", 0, 0.0, cfg)] + [
            EpisodeSpec(f"actor:{p}", f"seed-{s}", s, 0.05, cfg) for s in (0, 1)]
        per_seed.append(np.mean([run_episode(s).metrics["i_max_mean"] for s in specs]))
    assert np.isclose(rows[1]["i_max_mean"]["mean"], np.mean(per_seed))
    assert np.isclose(rows[1]["i_max_mean"]["std"], np.std(per_seed, ddof=1))
    table = table_markdown(rows)
    assert table.count("\n") == 4 and "| tiny | 2 | 0.00M | 1.5 min |" in table


def test_an_actors_training_cost_is_its_whole_run_plus_its_start(tmp_path):
    from gt_tracking_harness.ablation import training_cost

    start, tuned = tmp_path / "imitation", tmp_path / "tuned"
    for folder, steps, wall, init in ((start, 100, 10.0, ""), (tuned, 200, 20.0, str(start / "actor.pt"))):
        folder.mkdir()
        save_actor(folder / "actor.pt", make_actor(4, (4,)), (4,), {"timesteps": 1, "wall_time_s": 1.0})
        (folder / "run.json").write_text(json.dumps({"timesteps": steps, "wall_time_s": wall}))
        (folder / "args.json").write_text(json.dumps({"init": init}))
    assert training_cost(f"actor:{start / 'actor.pt'}") == (100, 10.0)
    assert training_cost(f"actor:{tuned / 'actor.pt'}") == (300, 30.0)
    (start / "actors").mkdir()
    save_actor(start / "actors" / "round_000.pt", make_actor(4, (4,)), (4,), {"timesteps": 7, "wall_time_s": 2.0})
    assert training_cost(f"actor:{start / 'actors' / 'round_000.pt'}") == (7, 2.0)
    assert training_cost("nash") is None
    # the recipe's validation curve: the start's rows, then the fine-tuning's after the start's whole run
    from gt_tracking_harness.ablation import validation_curve
    from gt_tracking_harness.run_records import write_evaluations

    write_evaluations(start / "evaluations.csv", [{"timesteps": 50.0, "i_max_mean": 12.0}, {"timesteps": 100.0, "i_max_mean": 11.0}])
    write_evaluations(tuned / "evaluations.csv", [{"timesteps": 0.0, "i_max_mean": 11.0}, {"timesteps": 200.0, "i_max_mean": 10.0}])
    curve = validation_curve(tuned / "actor.pt")
    assert [(r["timesteps"], r["i_max_mean"]) for r in curve] == [(50, 12), (100, 11), (100, 11), (300, 10)]


def test_shipped_actor_fits_the_paper_env_and_records_its_training():
    path = ROOT / "baselines" / "models" / "actor_n3.pt"
    _, data = load_actor(path)
    meta = data["meta"]
    assert meta["n_robots"] == 3 and meta["critic"] == "local" and meta["timesteps"] > 1_000_000
    run = json.loads((ROOT / "baselines" / "models" / "actor_n3.run.json").read_text())
    assert run["timesteps"] == run["imitation"]["timesteps"] + run["fine_tuning"]["timesteps"]
    env = gt_tracking_env.parallel_env(scenario="paper", max_cycles=50)
    obs, _ = env.reset(seed=0)
    policy = make_policy(f"actor:{path}")
    while env.agents:
        obs, *_ = env.step(policy.act(obs, env))


def test_training_validation_and_evaluation_seeds_never_meet():
    from gt_tracking_harness.learning import TRAIN_SEED_BASE, VALIDATION_SEED_BASE, train_seed
    from gt_tracking_env.batched import MAX_WORLDS

    evaluation = set(range(10))  # the evaluation script's seeds (and 0 for the canonical episode)
    validation = range(VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + 1000)
    assert not evaluation & set(validation)
    lowest = min(train_seed(s, r, 1) for s in range(3) for r in range(3))
    assert lowest == TRAIN_SEED_BASE > validation[-1]
    # a run's rounds of worlds stay inside its own stride, so runs of different seeds never share worlds
    assert train_seed(0, 100, MAX_WORLDS) + MAX_WORLDS <= train_seed(1, 0, MAX_WORLDS)


def test_batch_policy_decides_a_learned_policy_on_chosen_worlds_only():
    """A learned policy in a BatchPolicy acts on the chosen worlds' own observations (not the
    first worlds'); the others get action 1."""
    from baselines.batch import BatchPolicy

    batch = gt_tracking_env.batched_env(5, scenario="paper", init_noise=0.05)
    obs, _ = batch.reset(seed=3)
    shipped = str(Path(__file__).resolve().parents[1] / "baselines" / "models" / "actor_n3.pt")
    full = BatchPolicy(f"actor:{shipped}", 5).act(obs, batch)
    policy = BatchPolicy(f"actor:{shipped}", 5)
    for chosen in ([3, 1], np.array([False, False, True, False, True])):
        actions = policy.act(obs, batch, worlds=chosen)
        picked = np.flatnonzero(chosen) if np.asarray(chosen).dtype == bool else np.sort(chosen)
        rest = np.setdiff1d(np.arange(5), picked)
        assert np.array_equal(actions[picked], full[picked]) and (actions[rest] == 1).all()
        assert all(policy.infos[k]["mode"] == "learned" for k in picked)
    # the worlds differ (jittered starts), so taking the first worlds' observations would show
    assert len({tuple(row) for row in full.tolist()}) > 1


def test_shipped_actor_gives_its_recorded_logits():
    """A fixed input through baselines/models/actor_n3.pt gives the logits recorded when it was shipped
    (a changed layer, activation or weight shows here; argmax tests alone would not see a tanh
    squashing the output)."""
    actor, data = load_actor(Path(__file__).resolve().parents[1] / "baselines" / "models" / "actor_n3.pt")
    x = np.linspace(-1, 1, data["observation_size"], dtype=np.float32)
    with torch.no_grad():
        logits = actor(torch.from_numpy(np.stack([x, np.zeros_like(x), np.cos(3 * x)]))).numpy()
    recorded = [[-0.363460, -0.093737, 0.173143], [3.248088, -1.428189, -1.584906], [-0.854462, 2.773463, -1.073308]]
    np.testing.assert_allclose(logits, recorded, rtol=0, atol=2e-6)


def test_shipped_rollout_actor_records_its_teacher_and_gives_its_recorded_logits():
    """baselines/models/actor_n3_rollout.pt: DAgger on the rollout planner's labels (seed 1,
    its best validated round), a 3-robot actor whose fixed-input logits are those recorded when
    it was shipped."""
    from baselines.policies import learned_model_path

    path = ROOT / "baselines" / "models" / "actor_n3_rollout.pt"
    assert Path(learned_model_path("actor", "shipped-rollout-n3")) == path  # the name users pass
    actor, data = load_actor(path)
    meta = data["meta"]
    assert meta["n_robots"] == 3 and meta["teacher"].startswith("rollout(horizon=10")
    run = json.loads((ROOT / "baselines" / "models" / "actor_n3_rollout.run.json").read_text())
    assert run["best_round"] == meta["round"] and run["best_validation"]["timesteps"] == meta["timesteps"]
    x = np.linspace(-1, 1, data["observation_size"], dtype=np.float32)
    with torch.no_grad():
        logits = actor(torch.from_numpy(np.stack([x, np.zeros_like(x), np.cos(3 * x)]))).numpy()
    recorded = [[4.750776, -3.111601, -3.881349], [2.786911, -4.918876, 1.533422], [-0.754078, -1.134224, 3.191394]]
    np.testing.assert_allclose(logits, recorded, rtol=0, atol=2e-6)


class _RunsCode:
    """A pickle payload: unpickling it would call `open(marker, "w")`."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


@pytest.mark.parametrize("payload", ["state_dict", "meta", "whole"])
def test_an_actor_file_whose_pickle_runs_code_is_refused_without_running_it(tmp_path, payload):
    marker, path = tmp_path / "ran", tmp_path / "evil.pt"
    good = {"format": "gt-tracking-actor/1", "observation_size": 4, "n_actions": 3, "hidden": [8],
            "state_dict": make_actor(4, (8,)).state_dict(), "meta": {}}
    if payload == "whole":
        content = _RunsCode(marker)
    else:
        content = dict(good, **{payload: _RunsCode(marker)})
    torch.save(content, path)
    with pytest.raises(ValueError, match="is not an actor file we can load"):
        load_actor(path)
    assert not marker.exists(), "loading ran code from the file"


@pytest.mark.parametrize("missing", ["n_actions", "observation_size", "hidden", "state_dict"])
def test_an_actor_file_missing_a_key_is_one_clear_error(tmp_path, missing):
    path = tmp_path / "a.pt"
    data = {"format": "gt-tracking-actor/1", "observation_size": 4, "n_actions": 3, "hidden": [8],
            "state_dict": make_actor(4, (8,)).state_dict(), "meta": {}}
    del data[missing]
    torch.save(data, path)
    with pytest.raises(ValueError, match="is not an actor file we can load"):
        load_actor(path)


class _Recording:
    """Wraps an object and records its calls' arguments and results (copies)."""

    def __init__(self, inner, name, log):
        self.inner, self.name, self.log = inner, name, log

    def __getattr__(self, attr):
        value = getattr(self.inner, attr)
        if not callable(value):
            return value

        def call(*args, **kwargs):
            out = value(*args, **kwargs)
            self.log.append((self.name, attr, [np.copy(a) if isinstance(a, np.ndarray) else a for a in args], kwargs,
                             np.copy(out) if isinstance(out, np.ndarray) else out))
            return out
        return call


def test_imitation_labels_stay_the_teachers_under_perturbation_and_rounds_use_new_worlds():
    """`collect` with half the executed actions perturbed: every label is what the teacher
    returned at that state (not the perturbed action), the executed actions differ from the
    labels, and each round resets onto worlds no other round (or run seed) uses."""
    from baselines.batch import BatchPolicy
    from gt_tracking_harness.learning import train_seed

    class Bar:
        def update(self, n):
            pass

    args = imitation.Args(n_envs=3, round_steps=25, perturb=0.5)
    log: list = []
    batch = _Recording(gt_tracking_env.batched_env(3, **imitation.TRAIN_ENV.kwargs()), "batch", log)
    teacher = _Recording(BatchPolicy(args.teacher, 3), "teacher", log)
    actor = make_actor(batch.observation_layout.size, (8,))
    seeds = []
    for round_ in (0, 1, 2):
        log.clear()
        _, labels = imitation.collect(batch, teacher, actor, round_, args, np.random.default_rng(round_), Bar())
        decided = np.concatenate([out.ravel() for name, attr, _, _, out in log if (name, attr) == ("teacher", "act")])
        executed = np.concatenate([a[0].ravel() for name, attr, a, _, _ in log if (name, attr) == ("batch", "step")])
        assert np.array_equal(labels, decided.astype(np.int8))
        assert (executed != labels).mean() > 0.2  # the perturbation (and, from round 1, the actor) drove
        (seed,) = [kw.get("seed", a[0] if a else None) for name, attr, a, kw, _ in log if (name, attr) == ("batch", "reset")]
        assert seed == train_seed(args.seed, round_, args.n_envs)
        seeds.append(set(range(seed, seed + args.n_envs)))  # world k of the batch is seeded seed + k
    assert not (seeds[0] & seeds[1] or seeds[1] & seeds[2] or seeds[0] & seeds[2]), seeds
    other_run = set(range(train_seed(1, 0, 3), train_seed(1, 0, 3) + 3))
    assert not other_run & set().union(*seeds)


def test_validation_runs_on_its_own_seeds(monkeypatch):
    """The validations ask for episodes seeded from VALIDATION_SEED_BASE, none an evaluation seed."""
    from gt_tracking_harness import learning, run_records

    asked = []

    def fake_run(specs):
        asked.extend(specs)
        return []

    monkeypatch.setattr(run_records, "run_batched", fake_run)
    monkeypatch.setattr(run_records, "mean_metrics", lambda rows: {})
    run_records.evaluate_policy("straight", gt_tracking_env.EnvConfig(scenario="random"), learning.validation_seeds(4),
                                canonical=False)
    assert [s.seed for s in asked] == [learning.VALIDATION_SEED_BASE + k for k in range(4)]
    assert not {s.seed for s in asked} & set(range(100))  # the evaluation script's seeds are small


@pytest.mark.parametrize("name", ["actor:baselines/models/actor_n3.pt", "ppo:baselines/models/ppo_n3.zip"])
def test_a_learned_policy_for_another_team_size_is_refused_even_when_the_sizes_match(name):
    """N = 6 with 2 obstacles observed gives observations as long as N = 3 with 4 (29): the
    shipped models' files say N = 3, so the env at N = 6 is refused; at N = 3 they act."""
    root = Path(__file__).resolve().parents[1]
    kind, path = name.split(":")
    policy = make_policy(f"{kind}:{root / path}")
    assert policy.n_robots == 3
    env = gt_tracking_env.parallel_env(n_robots=6, obs_obstacles=2, max_cycles=5)
    obs, _ = env.reset(seed=0)
    assert env.observation_space("robot_0").shape == (29,)
    with pytest.raises(ValueError, match="was trained with N=3 robots; the env has N=6"):
        policy.act(obs, env)
    env = gt_tracking_env.parallel_env(max_cycles=5)
    obs, _ = env.reset(seed=0)
    assert set(policy.act(obs, env)) == set(env.possible_agents)


@pytest.mark.slow
def test_a_run_folder_is_locked_against_a_second_writer(tmp_path):
    """While one process holds a run folder, a trainer pointed at it refuses in one line."""
    from gt_tracking_harness.learning import lock_run_folder

    out = tmp_path / "r"
    # the holder takes the lock as lock_run_folder does, without importing the package (fast)
    code = ("import fcntl, os, sys, time; os.makedirs(sys.argv[1], exist_ok=True); "
            "f = open(os.path.join(sys.argv[1], '.lock'), 'a+'); fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB); "
            "f.truncate(0); f.write(f'pid {os.getpid()}\\n'); f.flush(); print('locked', flush=True); time.sleep(60)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, text=True,
                              cwd=Path(__file__).resolve().parents[1])
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert lock_run_folder(out) == f"pid {holder.pid}"
        for script, extra in (("train_imitation.py", []), ("train_mappo.py", ["--kl-coef", "0"])):
            assert_one_line_error(script, ["--out", str(out), *extra], "is being written by another run")
    finally:
        holder.kill()
        holder.wait()
    assert lock_run_folder(out) is None  # released with its process


def test_a_run_killed_before_its_first_checkpoint_can_start_again(tmp_path):
    """Records but no checkpoint.pt (killed early): --resume says to start again; a new run
    starts, keeping the old records aside."""
    out = tmp_path / "r"
    out.mkdir()
    (out / "actor.pt").write_bytes(b"half a run")
    (out / "args.json").write_text(__import__("gt_tracking_harness.learning", fromlist=["args_json"]).args_json(
        imitation.Args(out=str(out))))
    assert_one_line_error("train_imitation.py", ["--out", str(out), "--resume"],
                          "killed before its first checkpoint: start it again without --resume")
    from gt_tracking_harness.learning import start_run_folder

    class Parser:
        def error(self, message):
            raise AssertionError(message)

    args = imitation.Args(out=str(out))
    start_run_folder(Parser(), args)
    kept = out / "killed-before-checkpoint-0"
    assert (kept / "actor.pt").read_bytes() == b"half a run" and not (out / "actor.pt").exists()


@pytest.mark.slow
def test_a_refused_resume_changes_nothing_and_meaning_changes_are_refused(tmp_path):
    out = tmp_path / "r"
    assert imitation.main(["--out", str(out), "--rounds", "1", *TINY_IMITATION]) == 0
    before = (out / "args.json").read_bytes()
    assert_one_line_error("train_imitation.py", ["--out", str(out), "--resume", "--rounds", "1", "--n-epochs", "7"],
                          "already has 1 rounds")
    assert (out / "args.json").read_bytes() == before
    for flags, what in ((["--params", "K1=2"], "env.params"), (["--formation", "0.9"], "env.formation"),
                        (["--scenario", "paper"], "env.scenario"), (["--eval-episodes", "3"], "eval_episodes")):
        assert_one_line_error("train_imitation.py", ["--out", str(out), "--resume", "--rounds", "2", *flags],
                              f"cannot resume with another {what}")
    assert (out / "args.json").read_bytes() == before


@pytest.mark.slow
def test_trainers_refuse_an_out_that_is_a_file(tmp_path):
    path = tmp_path / "a-file"
    path.write_text("mine")
    for script, extra in (("train_imitation.py", []), ("train_mappo.py", ["--kl-coef", "0"])):
        assert_one_line_error(script, ["--out", str(path), *extra], "is a file, not a folder")
    assert path.read_text() == "mine"


@pytest.mark.slow
@pytest.mark.parametrize("script", ["train_imitation.py", "train_mappo.py", "train_ppo.py", "evaluate_baselines.py"])
def test_an_out_that_cannot_be_written_is_one_line(script):
    """/sys refuses new folders even to root (a read-only folder would not stop root here)."""
    out = Path("/sys/kernel/gt-tracking-run")
    if not Path("/sys/kernel").is_dir():
        pytest.skip("no /sys/kernel here")
    extra = {"train_mappo.py": ["--kl-coef", "0"], "evaluate_baselines.py": ["--policies", "straight", "--seeds", "0"]}
    assert_one_line_error(script, ["--out", str(out), *extra.get(script, [])], str(out))


@pytest.mark.parametrize("trainer", ["train_imitation", "train_mappo", "train_rllib"])
def test_an_args_json_with_the_old_names_resumes_under_the_new(trainer, tmp_path):
    """Run folders made before one vocabulary across the trainers (`hidden`, `n_worlds`,
    `val_every`, `lr`, `minibatch`, ...) and before the newer fields resume: each old name read
    as its new one, each newer field at the value those runs had."""
    import importlib

    from gt_tracking_harness.learning import args_json

    module = importlib.import_module(f"gt_tracking_harness.commands.{trainer}")
    new = module.parse(["--out", str(tmp_path), *(["--kl-coef", "0"] if trainer == "train_mappo" else [])])
    old_names = {v: k for k, v in module.Args.RENAMED_FIELDS.items()}
    stored = {old_names.get(k, k): v for k, v in json.loads(args_json(new)).items()
              if k not in module.Args.ADDED_FIELDS}
    assert set(old_names.values()) <= set(stored)
    (tmp_path / "args.json").write_text(json.dumps(stored))
    resumed = module.parse(["--out", str(tmp_path), "--resume"])
    assert resumed == dataclasses.replace(new, resume=True, **module.Args.ADDED_FIELDS)


def test_an_args_json_older_than_a_field_resumes_with_the_value_its_run_had(tmp_path):
    from gt_tracking_harness.commands import train_rllib
    from gt_tracking_harness.learning import args_json

    stored = json.loads(args_json(train_rllib.parse(["--out", str(tmp_path)])))
    del stored["num_envs_per_env_runner"]  # a run made before worlds per env runner existed
    (tmp_path / "args.json").write_text(json.dumps(stored))
    assert train_rllib.parse(["--out", str(tmp_path), "--resume"]).num_envs_per_env_runner == 1
    assert train_rllib.parse(["--out", str(tmp_path)]).num_envs_per_env_runner == 8  # a new run: the default
    stored["stray"] = 1  # an unknown key is still refused by name
    (tmp_path / "args.json").write_text(json.dumps(stored))
    with pytest.raises(SystemExit):
        train_rllib.parse(["--out", str(tmp_path), "--resume"])


def test_an_actor_keeps_one_torch_thread_once_the_engine_has_started_its_threads():
    """numba's thread pool starts at the engine's first parallel call and sets OpenMP's thread
    count (torch shares that libgomp): an actor loaded before it then ran torch on every core,
    its idle threads spinning (1.6 cores for a demo batch). Measured in a fresh process with
    two numba threads, where the pool has not started yet."""
    code = (
        "import numpy as np, torch, gt_tracking_env\n"
        "from baselines.policies import make_policy\n"
        "from baselines.batch import BatchPolicy\n"
        "policy = make_policy('actor:shipped-n3')\n"
        "batch = gt_tracking_env.batched_env(4)\n"
        "obs, _ = batch.reset(seed=0)\n"
        "batch.step(BatchPolicy('switching', 4).act(obs, batch))\n"  # numba's pool starts here at the latest
        "policy.act_worlds(obs.reshape(-1, obs.shape[-1]))\n"
        "print(torch.get_num_threads())\n"
    )
    env = {**__import__("os").environ, "NUMBA_NUM_THREADS": "2"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT, check=True)
    assert out.stdout.split()[-1] == "1", out.stdout + out.stderr
