"""The first use on a machine (`gt_tracking_env.first_use`): the kernels run as Python while a
helper process compiles them, with the compiled kernels' bits, and the process switches to
them when the helper is done."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gt_tracking_env
from baselines.batch import BatchPolicy
from baselines.policies import make_policy
from gt_tracking_env import first_use

ROOT = Path(__file__).resolve().parent.parent


def _episode(scenario: str, policy: str, steps: int, n_robots: int = 3, seed: int = 3) -> list:
    """Every step's observations, rewards, actions and infos (decision times aside); "random"
    drives the robots with random turns."""
    extra = dict(n_obstacles=12, formation=0.2) if scenario == "random" else {}  # contact-rich
    env = gt_tracking_env.parallel_env(scenario=scenario, n_robots=n_robots, **extra)
    obs, infos = env.reset(seed=seed)
    chooser = None if policy == "random" else make_policy(policy)
    rng = np.random.default_rng(0)
    out = [(obs, infos)]
    while env.agents and len(out) <= steps:
        actions = chooser.act(obs, env) if chooser else {a: int(rng.integers(3)) for a in env.agents}
        obs, rewards, _, _, infos = env.step(actions)
        out.append((obs, rewards, actions, {a: {k: v for k, v in i.items() if k != "decision_time"}
                                            for a, i in infos.items()}))
    return out


def _first_difference(a: list, b: list) -> str | None:
    if len(a) != len(b):
        return f"{len(a)} steps against {len(b)}"
    for t, (x, y) in enumerate(zip(a, b)):
        for part, (u, v) in enumerate(zip(x, y)):
            for agent in u:
                p, q = u[agent], v[agent]
                pairs = [(k, p[k], q[k]) for k in p] if isinstance(p, dict) else [("", p, q)]
                for key, m, n in pairs:
                    if not (m == n if isinstance(m, dict) else np.array_equal(m, n)):  # floats: bit for bit
                        return f"step {t}, part {part}, {agent} {key}: {m!r} against {n!r}"
    return None


def _contacts(episode: list) -> int:
    return sum(sum(i["collisions"].values()) if isinstance(i["collisions"], dict) else int(np.sum(i["collisions"]))
               for step in episode[1:] for i in step[3].values())


@pytest.mark.parametrize("scenario, policy, steps, n_robots", [
    ("paper", "team_optimum", 120, 3),  # a last bit apart at step 23 with Python's ** 2
    ("paper", "switching", 400, 3),  # ... at step 215: the turn
    ("paper", "nash", 300, 5),
    ("random", "random", 150, 3),  # contacts: chipmunk's calls by address, from Python
    ("random", "stackelberg", 150, 4),
])
def test_interpreted_kernels_give_the_compiled_bits(scenario, policy, steps, n_robots):
    compiled = _episode(scenario, policy, steps, n_robots)
    with first_use.interpreting():
        assert first_use.interpreted()
        interpreted = _episode(scenario, policy, steps, n_robots)
    assert not first_use.interpreted()
    assert _first_difference(compiled, interpreted) is None, _first_difference(compiled, interpreted)
    if scenario == "random":
        assert _contacts(compiled) > 0, "the contact-rich episode met no contact"


def test_interpreted_batches_and_batched_decisions_give_the_compiled_bits():
    def run() -> list:
        batch = gt_tracking_env.batched_env(n_worlds=3, scenario="random", n_obstacles=12, formation=0.2)
        policy = BatchPolicy("switching", 3)
        obs, _ = batch.reset(seed=5)
        rng, out = np.random.default_rng(1), []
        for t in range(60):  # random turns first: into contact range
            actions = rng.integers(3, size=(3, batch.n_robots)) if t < 40 else policy.act(obs, batch)
            obs, rewards, terminated, truncated, infos = batch.step(actions)
            out.append((obs.copy(), rewards.copy(), actions.copy(), infos["I2"].copy()))
        spaces.append(batch._spaces.any())  # a world came in contact range: chipmunk stepped it
        return out

    spaces: list[bool] = []
    compiled = run()
    with first_use.interpreting():
        interpreted = run()
    for t, (x, y) in enumerate(zip(compiled, interpreted)):
        for a, b in zip(x, y):
            assert np.array_equal(a, b), f"step {t}"
    assert spaces == [True, True], "no world came in contact range"


def test_the_kernels_are_swapped_back_after_the_block():
    from gt_tracking_env import _batch_kernels, _kernels

    before = _kernels.distance, _batch_kernels.step_worlds, _batch_kernels.call_set_vector, _kernels.math
    with first_use.interpreting():
        assert _kernels.distance is before[0].py_func
        assert _batch_kernels.call_set_vector is not before[2]
        assert _kernels.math.hypot is np.hypot  # numba calls the C library's hypot; CPython's differs
        with pytest.raises(RuntimeError, match="already run as Python"):
            with first_use.interpreting():
                pass
    assert (_kernels.distance, _batch_kernels.step_worlds, _batch_kernels.call_set_vector, _kernels.math) == before


def test_a_bad_mode_is_refused_with_the_values_expected(monkeypatch):
    monkeypatch.setenv(first_use.MODE_VARIABLE, "fast")
    with pytest.raises(ValueError, match=r"GT_TRACKING_ENV_FIRST_USE='fast'; expected one of \('interpret', 'compile'\)"):
        first_use.mode()


def test_the_compile_mode_and_a_large_batch_start_no_helper(monkeypatch):
    monkeypatch.setenv(first_use.MODE_VARIABLE, "compile")
    assert not first_use.start(1)
    monkeypatch.setenv(first_use.MODE_VARIABLE, "interpret")
    assert not first_use.start(first_use.MAX_INTERPRETED_WORLDS + 1)
    assert first_use._state.helper is None and not first_use.interpreted()


def test_python_calls_kernels_through_their_module():
    """The swap replaces a module's names: a kernel imported by name into another module would
    stay compiled there (and compile in a process that runs interpreted)."""
    kernel_modules = {"gt_tracking_env._kernels", "gt_tracking_env._batch_kernels", "baselines._kernels",
                      "baselines._batch_kernels"}
    import importlib

    found = []
    for folder in ("gt_tracking_env", "baselines", "gt_tracking_harness"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            if name in kernel_modules:
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module:
                    base = node.module if node.level == 0 else ".".join(name.split(".")[:-node.level] + [node.module])
                    if base in kernel_modules:
                        module = importlib.import_module(base)
                        found += [f"{name}: {a.name}" for a in node.names if hasattr(getattr(module, a.name), "py_func")]
    assert found == []


_COLD = """
import json, sys, time
import gt_tracking_env
from baselines.policies import make_policy
from gt_tracking_env import first_use
t = time.perf_counter()
env = gt_tracking_env.parallel_env()
obs, _ = env.reset(seed=3)
policy = make_policy("switching")
modes, rewards, steps = [first_use.interpreted()], [], int(sys.argv[1])
while len(rewards) < steps if steps else modes[-50:].count(False) < 50:  # (0: until 50 steps ran compiled)
    if not env.agents:
        obs, _ = env.reset()  # the next episode, from the env's generator
    obs, r, _, _, _ = env.step(policy.act(obs, env))
    rewards.append(r["robot_0"])
    modes.append(first_use.interpreted())  # the switch comes at a step (`refresh`)
    if len(modes) == 3:
        start = time.perf_counter() - t
print(json.dumps({"interpreted": modes, "rewards": rewards, "start": start}))
"""


def _run(code: str, cache: Path, *args: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=600, cwd=ROOT,
                          env=dict(os.environ, NUMBA_CACHE_DIR=str(cache), **env))


def test_a_first_use_runs_interpreted_then_switches_to_the_helpers_kernels(tmp_path):
    """An empty cache: the first steps run at once as Python, a helper compiles, the episode
    goes on compiled — the same rewards as an episode compiled from its start."""
    out = _run(_COLD, tmp_path / "cache", "0", GT_TRACKING_ENV_FIRST_USE="interpret")  # until 50 steps compiled
    assert out.returncode == 0, out.stderr
    run = json.loads(out.stdout)
    assert "compiling the kernels for this machine in a helper process" in out.stderr
    assert run["interpreted"][0] and not run["interpreted"][-1], "expected interpreted first, compiled last"
    assert run["start"] < 5.0  # reset, two steps and decisions without compiling (not a timing test: ~0.1 s)
    steps = len(run["rewards"])
    compiled = _run(_COLD, tmp_path / "cache", str(steps), GT_TRACKING_ENV_FIRST_USE="interpret")  # cached now
    assert compiled.returncode == 0, compiled.stderr
    again = json.loads(compiled.stdout)
    assert not any(again["interpreted"]) and "helper" not in compiled.stderr
    assert again["rewards"] == run["rewards"]


def test_a_failed_helper_is_said_and_the_process_compiles_itself():
    code = """
import gt_tracking_env
from gt_tracking_env import first_use
first_use._WORKLOADS[:] = ["gt_tracking_env.no_such_module:workload"]
assert first_use.start(1)
first_use.wait()
env = gt_tracking_env.parallel_env()
env.reset(seed=0)
print(first_use.interpreted())
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, cwd=ROOT,
                         env=dict(os.environ, GT_TRACKING_ENV_FIRST_USE="interpret"))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
    assert "the compiling helper failed (exit 1: ModuleNotFoundError: No module named 'gt_tracking_env.no_such_module')" \
        in out.stderr


@pytest.fixture
def helper_stand_in():
    """Starts a process that stands in for the compiling helper: it exits (0) after `seconds`."""
    import tempfile

    started = []

    def start(seconds: float) -> subprocess.Popen:
        started.append(subprocess.Popen([sys.executable, "-c", f"import time; time.sleep({seconds})"]))
        first_use._state.helper, first_use._state.log = started[-1], tempfile.TemporaryFile()
        return started[-1]

    yield start
    for helper in started:
        helper.wait()
    first_use._state.helper = None


def test_a_step_switches_to_the_compiled_kernels_once_the_helper_is_done(helper_stand_in):
    env = gt_tracking_env.parallel_env()
    env.reset(seed=0)
    with first_use.interpreting():
        helper = helper_stand_in(1.0)
        env.step({a: 1 for a in env.agents})
        helper.wait()
        assert first_use.interpreted()  # nothing switches between steps
        env.step({a: 1 for a in env.agents})
        assert not first_use.interpreted()


def test_a_large_batch_waits_for_the_helper_and_runs_compiled(helper_stand_in, capsys):
    with first_use.interpreting():
        helper = helper_stand_in(0.5)
        batch = gt_tracking_env.batched_env(n_worlds=first_use.MAX_INTERPRETED_WORLDS + 1)
        assert not first_use.interpreted() and helper.returncode == 0
    assert "waiting for the kernels being compiled" in capsys.readouterr().err
    batch.reset(seed=0)


def test_helpers_of_one_cache_compile_one_after_another(tmp_path):
    """Processes started together (a vector env's workers) each start a helper: they take
    turns, so the later ones load what the first compiled instead of compiling it again."""
    (tmp_path / "slow_workload.py").write_text(
        "import os, time\n"
        "def run():\n"
        "    start = time.time()\n"
        "    time.sleep(1.0)\n"
        f"    with open({str(tmp_path / 'times')!r}, 'a') as f:\n"
        "        f.write(f'{start} {time.time()}\\n')\n")
    env = dict(os.environ, PYTHONPATH=str(tmp_path), NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    helpers = [subprocess.Popen([sys.executable, "-c", first_use._HELPER, "slow_workload:run"], env=env, cwd=ROOT)
               for _ in range(2)]
    assert [h.wait(timeout=120) for h in helpers] == [0, 0]
    (a0, a1), (b0, b1) = sorted(tuple(map(float, line.split())) for line in (tmp_path / "times").read_text().splitlines())
    assert b0 >= a1, f"the helpers compiled side by side: {a0:.2f}-{a1:.2f} and {b0:.2f}-{b1:.2f}"
