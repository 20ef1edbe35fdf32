"""The benchmark script runs end to end with a tiny budget (no timing assertions)."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # the benchmark script in a subprocess


def test_benchmark_quick_smoke(tmp_path):
    out = tmp_path / "bench.json"
    res = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--quick", "--sections",
         "env,decisions,large_teams,episodes,batched_decisions,snapshots,cold_start", "--out", str(out),
         "--figure", str(tmp_path / "latency.png"),
         "--search-figure", str(tmp_path / "search.png")],
        capture_output=True, text=True, check=True, cwd=ROOT,
    )
    assert "Raw env.step throughput" in res.stdout and "| ours paper N=3 |" in res.stdout
    data = json.loads(out.read_text())
    assert {"meta", "env", "decisions", "large_teams", "episodes"} <= set(data)
    assert [r["n_robots"] for r in data["large_teams"]] == [3, 5, 8, 16, 32, 64]
    # figures only, no timing verdicts: a --quick run on a busy machine may reorder close times
    assert all(r["nash_br_median_us"] > 0 and r["switching_over_nash"] > 0 for r in data["large_teams"])
    assert (tmp_path / "search.png").stat().st_size > 0
    assert all(r["steps_per_s"] > 0 for r in data["env"])
    assert [r["episode_step"] for r in data["snapshots"]] == [10, 100]
    assert all(r["snapshot_restore_us"] > 0 and r["deepcopy_us"] > 0 for r in data["snapshots"])
    assert [r["n_robots"] for r in data["decisions"]] == [2, 3, 4, 5, 6, 7, 8]
    assert {r["policy"] for r in data["episodes"]} >= {"nash", "stackelberg", "switching"}
    assert (tmp_path / "latency.png").stat().st_size > 0
    assert [(r["n_robots"], r["method"]) for r in data["batched_decisions"]] == [
        (3, "exhaustive"), (8, "exhaustive"), (16, "best_response")]
    assert all(r["compiled_us_1_thread"] > 0 and r["per_world_python_us"] > 0 for r in data["batched_decisions"])
    [cold] = data["cold_start"]  # quick: the interpreted first use only
    assert cold["run"] == "interpret, empty cache" and cold["interpreted"] and cold["first_use_s"] > 0
    for peer in data["missing_peers"]:  # a missing peer is said, not silently dropped
        assert f"missing peer: {peer}" in res.stdout


def test_benchmark_rejects_unknown_section():
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--sections", "gpu"],
                         capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 2 and "gpu" in res.stderr


def test_mpe2_is_found_under_its_current_or_previous_name():
    pytest.importorskip("mpe2")
    from gt_tracking_harness import benchmark as bm

    assert bm.simple_spread().__name__ in ("mpe2.simple_spread_v4", "mpe2.simple_spread_v3")


def test_benchmark_batched_sections(tmp_path):
    out = tmp_path / "bench.json"
    res = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--quick", "--sections", "batched,batched_scaling",
         "--out", str(out), "--batched-figure", str(tmp_path / "batched.png")],
        capture_output=True, text=True, check=True, cwd=ROOT,
    )
    data = json.loads(out.read_text())
    phases = sorted({1, len(os.sched_getaffinity(0))})  # one core, then every core
    for label in ("paper", "contact-rich"):
        ours = [r for r in data["batched"] if r["sim"] == f"ours, batched ({label}, N=3)"]
        assert sorted((r["cores"], r["worlds"]) for r in ours) == [(c, b) for c in phases for b in (1, 64)]
        assert all(r["world_steps_per_s"] > 0 and 0 <= r["free_space_share"] <= 1 for r in ours)
    assert all(r["vs_one_core"] > 0 for r in data["batched"] if r["cores"] > 1)
    for peer, module in (("VMAS", "vmas"), ("JaxMARL", "jaxmarl")):  # a row per peer, or a missing-peer line
        rows = [r for r in data["batched"] if r["sim"].startswith(peer)]
        assert rows or f"missing peer: {peer}" in res.stdout, peer
    scaling = data["batched_scaling"]
    assert {(r["worlds"], r["n_robots"]) for r in scaling} == {(1, 3), (16, 3), (256, 3), (256, 8)}
    assert all(math.isfinite(r["memory_kib_per_world"]) and 0 <= r["space_share"] <= 1 for r in scaling)
    assert all(math.isfinite(r["memory_kib_per_world_paper"]) and 0 <= r["space_share_contact_rich"] <= 1
               for r in scaling if r["n_robots"] == 3)
    shares = next(r for r in scaling if "physics_share" in r)
    assert abs(sum(shares[f"{k}_share"] for k in ("physics", "model", "observations", "python")) - 1) < 1e-9
    assert (tmp_path / "batched.png").stat().st_size > 0 and "Batched engines" in res.stdout
