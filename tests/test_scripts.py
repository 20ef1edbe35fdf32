"""Every study command runs end to end at a tiny budget, so a renamed helper cannot break a
script silently (the evaluation, trainers, benchmark and headroom have their own files)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg"}

pytestmark = pytest.mark.slow


def run(module: str, *args: str) -> subprocess.CompletedProcess:
    res = subprocess.run([sys.executable, "-m", f"gt_tracking_harness.commands.{module}", *args], cwd=ROOT,
                         capture_output=True, text=True, env=ENV, timeout=900)
    assert res.returncode == 0, f"{module} {' '.join(args)}:\n{res.stderr[-3000:]}"
    return res


@pytest.mark.parametrize("study,files", [
    ("sweep", ["sweep.json", "sweep_episodes.csv", "sweep_pareto.png"]),
    ("separability", ["separability.json", "separability.png"]),
    ("readings", ["readings.json", "readings.md", "readings_episodes.csv"]),
])
def test_each_reproduction_study_runs(study, files, tmp_path):
    run("reproduction", study, "--episodes", "1", "--max-cycles", "25", "--workers", "2", "--out", str(tmp_path))
    for name in files:
        assert (tmp_path / name).stat().st_size > 0, name
    data = json.loads((tmp_path / f"{study}.json").read_text())
    assert data["env"]["max_cycles"] == 25


def test_the_large_team_episodes_study_runs(tmp_path):
    run("large_teams", "episodes", "--sizes", "3,4", "--episodes", "1", "--max-cycles", "20", "--out", str(tmp_path))
    assert (tmp_path / "episodes.json").is_file()


def test_the_large_team_factors_and_the_scaled_task_run(tmp_path):
    run("large_teams", "factors", "--sizes", "3,6", "--episodes", "2", "--max-cycles", "20", "--out", str(tmp_path))
    rows = json.loads((tmp_path / "factors.json").read_text())["rows"]
    assert [r["factor"] for r in rows if r["n_robots"] == 6][:2] == ["paper", "formation radius 1.0 m"]
    assert all(r["episodes"] == 2 for r in rows) and len(rows) == 2 * 13
    pivot = (tmp_path / "factors_by_n.md").read_text().splitlines()
    assert pivot[0] == "| factor | N = 3 | N = 6 |" and len(pivot) == 2 + 13
    run("large_teams", "scaling", "--task", "large_team", "--batched", "--sizes", "6", "--episodes", "2",
        "--max-cycles", "20", "--policies", "nash", "--out", str(tmp_path / "scaled"))
    data = json.loads((tmp_path / "scaled" / "scaling.json").read_text())
    assert data["task"] == "large_team" and [(r["n_robots"], r["episodes"]) for r in data["rows"]] == [(6, 2)]
    run("large_teams", "breakup", "--sizes", "6", "--max-cycles", "30", "--out", str(tmp_path / "b"),
        "--figure", str(tmp_path / "b" / "b.png"))
    rows = json.loads((tmp_path / "b" / "breakup.json").read_text())["rows"]
    assert [(r["task"], r["steps"]) for r in rows] == [("paper", 30), ("large_team", 30)]
    assert (tmp_path / "b" / "b.png").stat().st_size > 10_000


def test_the_ablation_runs_on_the_shipped_actor(tmp_path):
    pytest.importorskip("torch")
    res = run("ablation", "--method", "switching=switching", "--method",
              f"actor={ROOT / 'baselines' / 'models' / 'actor_n3.pt'}", "--episodes", "1", "--max-cycles", "25",
              "--out", str(tmp_path))
    assert "switching" in (tmp_path / "ablation.md").read_text()
    for name in ("ablation.md", "ablation.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    # the shipped actor has no run folder around it: no curves, and the script does not claim any
    assert not (tmp_path / "learning_curves.png").exists() and "no learning curves" in res.stdout
