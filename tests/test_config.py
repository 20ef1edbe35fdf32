"""EnvConfig: one checked record of the env's configuration, shared by the env, the evaluation
and training; its JSON form; the shared CLI flags that fill it."""

import json

import numpy as np
import pytest

import gt_tracking_env
from gt_tracking_harness.cli import env_config, params_overrides
from gt_tracking_env import EnvConfig, Params


def test_env_is_built_from_its_config_record():
    env = gt_tracking_env.parallel_env(scenario="random", n_robots=4, n_obstacles=3, params={"Ith": 8.5},
                                       formation=0.9)
    c = env.config
    assert (c.scenario, c.n_robots, c.n_obstacles, c.params.Ith, c.formation) == ("random", 4, 3, 8.5, 0.9)
    assert env.params is c.params and env.n_robots == 4
    np.testing.assert_allclose(np.linalg.norm(env.formation_offsets, axis=1), 0.9)
    assert gt_tracking_env.parallel_env(**c.kwargs()).config == c


def test_defaults_are_resolved_and_json_round_trips():
    paper = EnvConfig()
    assert paper.n_obstacles == 2 and paper.params == Params()
    offsets = [[-0.8, 0.0], [0.0, 0.8], [0.0, -0.8]]
    c = EnvConfig(scenario="random", n_obstacles=0, formation=np.array(offsets), params=Params(K1=(1.0, 2.0, 3.0)))
    back = EnvConfig.from_dict(json.loads(json.dumps(c.to_dict())))
    assert back == c and hash(back) == hash(c)
    np.testing.assert_array_equal(back.formation_offsets, offsets)
    with pytest.raises(ValueError, match=r"unknown keys \['colour'\]"):
        EnvConfig.from_dict({"colour": 1})


def test_complex_formation_is_refused():
    with pytest.raises(ValueError, match="formation offsets must be real"):
        EnvConfig(formation=np.array([[-0.8, 0.1j], [0.0, 0.8], [0.0, -0.8]]))


def test_command_line_overrides_reach_the_config():
    base = EnvConfig(scenario="random", n_obstacles=5)
    c = env_config(base, {"params": params_overrides("Ith=8.4,K4=2"), "n_robots": 4})
    assert c.params == Params(Ith=8.4, K4=2.0) and c.n_robots == 4 and c.n_obstacles == 5
    assert env_config(base, {"scenario": "paper"}).n_obstacles == 2  # the new family's default
    assert params_overrides("K1=1:2:3") == {"K1": (1.0, 2.0, 3.0)}
    with pytest.raises(ValueError, match=r"--n-robots must be in 1..64, got 70"):
        env_config(base, {"n_robots": 70})
    with pytest.raises(ValueError, match=r"Params.Ith must be finite"):
        env_config(base, {"params": {"Ith": float("inf")}})


def test_a_read_only_install_caches_the_kernels_in_a_temporary_folder(monkeypatch, tmp_path):
    """With the package folders and the user's cache unwritable (os.access says so; as root the
    file modes would not), numba is pointed at a folder of the temporary directory, so the
    kernels still import; a NUMBA_CACHE_DIR the user set is kept."""
    import os

    from numba.core import config as numba_config

    from gt_tracking_env import _numba_cache

    monkeypatch.setattr(numba_config, "CACHE_DIR", "")
    monkeypatch.setattr(os, "access", lambda path, mode: False)
    monkeypatch.setattr(_numba_cache.tempfile, "gettempdir", lambda: str(tmp_path))
    chosen = _numba_cache.ensure_cache_dir()
    assert chosen and chosen.startswith(str(tmp_path)) and numba_config.CACHE_DIR == chosen
    assert _numba_cache.ensure_cache_dir() is None  # now set: kept
    monkeypatch.setattr(numba_config, "CACHE_DIR", "")
    monkeypatch.setattr(os, "access", lambda path, mode: True)
    assert _numba_cache.ensure_cache_dir() is None and numba_config.CACHE_DIR == ""
