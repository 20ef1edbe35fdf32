"""gt-tracking-env: multi-robot target tracking among obstacles (Inujima et al., 2014).

    import gt_tracking_env
    env = gt_tracking_env.parallel_env()          # paper scenario, 3 robots
    obs, infos = env.reset(seed=0)
    batch = gt_tracking_env.batched_env(n_worlds=1024, scenario="random")   # B worlds at once

Registered with PettingZoo as ``gt_tracking/TargetTracking-v0`` (parallel and AEC) where
PettingZoo has a registry (1.27 and later; `parallel_env` / `env` work on every version).
"""

from ._numba_cache import ensure_cache_dir as _ensure_cache_dir

_ensure_cache_dir()  # before any kernel is defined: a read-only install still imports

try:
    from pettingzoo import register as _register
except ImportError:  # PettingZoo < 1.27: no registry, nothing to register with
    _register = None

from . import model, scenarios
from .batched import BatchedEnv, batched_env
from .config import MAX_ROBOTS, EnvConfig
from .env import TargetTrackingEnv, env, parallel_env
from .model import GameState, cost_tensor
from .observations import ObservationLayout, StateLayout
from .params import Params

__version__ = "0.1.0"
ENV_ID = "gt_tracking/TargetTracking-v0"

__all__ = [
    "ENV_ID", "MAX_ROBOTS", "BatchedEnv", "EnvConfig", "GameState", "ObservationLayout", "Params", "StateLayout",
    "TargetTrackingEnv", "batched_env", "cost_tensor", "env", "model", "parallel_env", "scenarios",
]

if _register is not None:
    _register("parallel", ENV_ID, entry_point="gt_tracking_env.env:parallel_env")
    _register("aec", ENV_ID, entry_point="gt_tracking_env.env:env")
