"""The documentation holds: every Python block of README.md and docs/ runs, the README's seeded
example is reproducible, the site builds with its links and anchors checked, the env's summary
table matches the env, nothing points outside the repository, every command documents every
argument with one default, and the wheel works installed outside the checkout."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import venv
from pathlib import Path

import pytest

import gt_tracking_env

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
COMMANDS = ["evaluate", "train-ppo", "train-imitation", "train-mappo", "train-rllib", "benchmark", "reproduction",
            "large-teams", "ablation", "headroom"]
#: Modules a block may need that are optional extras: a block importing one that is missing is skipped.
OPTIONAL = {"torch", "torchrl", "tensordict", "stable_baselines3", "ray", "benchmarl", "vmas", "jax", "jaxmarl"}


def python_blocks(text: str) -> list[tuple[int, str]]:
    """(line, code) of every ```python block."""
    blocks, lines = [], text.splitlines()
    k = 0
    while k < len(lines):
        if lines[k].strip() == "```python":
            start, k = k + 1, k + 1
            while lines[k].strip() != "```":
                k += 1
            blocks.append((start + 1, "\n".join(lines[start:k])))
        k += 1
    return blocks


BLOCKS = [pytest.param(page, line, code, id=f"{page.name}:{line}")
          for page in PAGES for line, code in python_blocks(page.read_text())]


def run_block(code: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=600, env=env)


def test_the_collector_finds_the_blocks_it_must_run():
    names = {p.values[0].name for p in BLOCKS}
    assert {"README.md", "environment.md", "batched_engine.md", "development.md", "libraries.md"} <= names
    assert python_blocks("text\n```python\nx = 1\n```\n```sh\nls\n```\n") == [(3, "x = 1")]


@pytest.mark.slow
@pytest.mark.parametrize("page,line,code", BLOCKS)
def test_every_python_block_runs(page, line, code, tmp_path):
    """Each block alone, in a fresh interpreter, in an empty folder (so it cannot lean on the
    checkout's files or on another block)."""
    res = run_block(code, tmp_path)
    missing = re.search(r"ModuleNotFoundError: No module named '([\w.]+)'", res.stderr)
    if res.returncode and missing and missing.group(1).split(".")[0] in OPTIONAL:
        pytest.skip(f"{page.name}:{line} needs {missing.group(1)} (an optional extra)")
    assert res.returncode == 0, f"{page.name}:{line} failed:\n{res.stderr[-3000:]}"


def test_the_readme_example_gives_the_same_total_reward_twice(tmp_path):
    example = next(code for _, code in python_blocks((ROOT / "README.md").read_text()) if "total reward" in code)
    first, second = run_block(example, tmp_path), run_block(example, tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    assert re.fullmatch(r"total reward -?\d+\.\d\d\n", first.stdout), first.stdout
    assert first.stdout == second.stdout


def test_reset_seeds_the_agents_spaces():
    env = gt_tracking_env.parallel_env()

    def draws(seed):
        env.reset(seed=seed)
        return [int(env.action_space(a).sample()) for a in env.agents for _ in range(20)]

    assert draws(3) == draws(3)
    assert draws(3) != draws(4)
    env.reset(seed=3)
    a0 = [int(env.action_space("robot_0").sample()) for _ in range(20)]
    env.reset(seed=3)
    a1 = [int(env.action_space("robot_1").sample()) for _ in range(20)]
    assert a0 != a1  # each agent its own stream


def summary_rows(env) -> dict[str, str]:
    """The rows of the PettingZoo-style summary table that depend on the env, from the env."""
    env.reset(seed=0)
    obs, state = env.observation_space(env.agents[0]), env.state_space
    return {
        "Agents": f"`agents = {env.possible_agents}`",
        "Agent count": f"{len(env.possible_agents)} (`n_robots`: 1 to {gt_tracking_env.MAX_ROBOTS})",
        "Action shape": f"{env.action_space(env.agents[0]).shape or (1,)}",
        "Action values": f"Discrete({env.action_space(env.agents[0]).n}): turn rate −π/6, 0, +π/6 rad/s",
        "Observation shape": f"{obs.shape}",
        "Observation values": f"Box({obs.dtype}): unit terms in [−1, 1] or [0, 1], positions in "
                              f"[−{obs.high.max():.0f}, {obs.high.max():.0f}] m (`distance_bound`)",
        "State shape": f"{state.shape}",
        "State values": f"Box({state.dtype}): unit terms in [−1, 1] or [0, 1], positions in "
                        f"[−{state.high.max():.0f}, {state.high.max():.0f}] m (`coordinate_bound`)",
    }


@pytest.mark.parametrize("page", ["README.md", "docs/environment.md"])
def test_the_summary_table_matches_the_env(page):
    text = (ROOT / page).read_text()
    for key, value in summary_rows(gt_tracking_env.parallel_env()).items():
        assert f"| {key} | {value} |" in text, f"{page}: row {key!r} should read {value!r}"


def test_the_readme_stays_short_and_its_first_screen_in_order():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    order = ["docs/switching_paper.gif", "pip install", "make demo", "reset(seed=0)", "| Import |",
             "## Results on the paper scenario", "score_policy"]
    places = [text.index(s) for s in order]
    assert places == sorted(places), dict(zip(order, places))


def tracked_text_files() -> list[Path]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode:
        pytest.skip("not a git checkout")
    paths = [ROOT / p for p in out.stdout.splitlines()]
    return [p for p in paths if p.suffix in {".py", ".md", ".toml", ".yml", ".cff", ".txt", ".json"} or p.name == "Makefile"]


def test_nothing_refers_outside_the_repository():
    bad = re.compile(r"\bSPEC\b|\.\./shared|shared folder|paper-inujima")
    hits = [f"{p.relative_to(ROOT)}:{n}" for p in tracked_text_files() if p.is_file() and p.name != "test_docs.py"
            for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1) if bad.search(line)]
    assert not hits, hits


def test_docs_site_builds_strictly(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("material")
    res = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path)],
                         cwd=ROOT, capture_output=True, text=True, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert res.returncode == 0, res.stderr[-3000:]
    assert (tmp_path / "model" / "index.html").is_file()


def test_a_broken_link_or_anchor_fails_the_site_build(tmp_path):
    """The check above is live: a copy of the docs with one dead anchor does not build."""
    pytest.importorskip("mkdocs")
    pytest.importorskip("material")
    import shutil

    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    shutil.copy(ROOT / "mkdocs.yml", tmp_path / "mkdocs.yml")
    page = tmp_path / "docs" / "index.md"
    page.write_text(page.read_text() + "\nSee [the gaps](model.md#no-such-section).\n")
    res = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict"], cwd=tmp_path,
                         capture_output=True, text=True, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert res.returncode != 0 and "no-such-section" in res.stderr


def option_entries(help_text: str) -> list[str]:
    """Each option's entry of an argparse --help (its signature and help, whitespace folded)."""
    body = help_text.split("options:", 1)[1] if "options:" in help_text else help_text
    return [" ".join(e.split()) for e in re.split(r"\n(?=  -)", body) if e.strip().startswith("-")]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_argument_has_help_with_one_default(command):
    module = "evaluate_baselines" if command == "evaluate" else command.replace("-", "_")
    res = subprocess.run([sys.executable, "-m", f"gt_tracking_harness.commands.{module}", "--help"],
                         capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    entries = option_entries(res.stdout)
    assert len(entries) >= 3
    for entry in entries:
        if entry.startswith("-h, --help"):
            continue
        signature = re.match(r"(-[-\w]+(?: [A-Z_:,\[\].{}\w-]+)?(?:, -[-\w]+(?: [A-Z_:\w-]+)?)*)", entry).group(1)
        assert entry[len(signature):].strip(), f"{command}: {signature} has no help"
        assert entry.count("(default") <= 1, f"{command}: {entry}"


@pytest.mark.slow
def test_the_wheel_installed_outside_the_checkout_evaluates_a_shipped_model(tmp_path):
    """Build the wheel, install it into a fresh venv (its dependencies taken from this
    interpreter's site-packages, so nothing is downloaded), and from a folder outside the
    checkout run the installed command on the shipped actor."""
    import site

    dist = tmp_path / "dist"
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                          "-w", str(dist), str(ROOT)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]
    wheel = next(dist.glob("gt_tracking_env-*.whl"))
    import zipfile

    names = zipfile.ZipFile(wheel).namelist()
    assert {n.split("/")[0] for n in names if not n.startswith("gt_tracking_env-")} == {
        "gt_tracking_env", "baselines", "gt_tracking_harness"}
    assert {"baselines/models/actor_n3.pt", "baselines/models/actor_n3_rollout.pt", "baselines/models/ppo_n3.zip",
            "gt_tracking_env/py.typed"} <= set(names)

    fresh = tmp_path / "venv"
    venv.create(fresh, with_pip=False)
    python = fresh / "bin" / "python"
    own = subprocess.run([str(python), "-c", "import site; print(site.getsitepackages()[0])"],
                         capture_output=True, text=True, check=True).stdout.strip()
    # dependencies from here; a path listed in a .pth is not scanned for .pth files, so this
    # interpreter's editable install of the checkout does not come along
    Path(own, "deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    res = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "-q",
                          str(wheel)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]
    away = tmp_path / "elsewhere"
    away.mkdir()
    where = subprocess.run([str(python), "-c", "import gt_tracking_env, baselines; print(gt_tracking_env.__file__)"],
                           cwd=away, capture_output=True, text=True)
    assert where.returncode == 0 and where.stdout.startswith(own), where.stdout + where.stderr
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg"}
    res = subprocess.run([str(fresh / "bin" / "gt-tracking-evaluate"), "--policies", "nash,actor:shipped-n3",
                          "--episodes", "1", "--no-canonical", "--max-cycles", "60", "--workers", "1", "--no-figures",
                          "--quiet", "--out", str(away / "results")], cwd=away, capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = (away / "results" / "metrics.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[2].startswith("actor:shipped-n3,"), rows
