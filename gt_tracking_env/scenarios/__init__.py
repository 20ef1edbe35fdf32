"""Scenario families and their registry.

A family is one file with a `ScenarioFamily` subclass (see `base.py`); registering it here
makes it a value of the env's `scenario=` config and of the scripts' `--scenario`.
"""

from __future__ import annotations

from .base import ARENA_MARGIN, Route, Scenario, ScenarioFamily, arena_around, initial_poses
from .paper import PaperScenario
from .random_routes import RandomScenario

#: Every scenario family by name, read by the env and the scripts.
SCENARIOS: dict[str, ScenarioFamily] = {}


def register(family: ScenarioFamily) -> ScenarioFamily:
    """Add a family to `SCENARIOS` under its `name` (a name may be registered once)."""
    if family.name in SCENARIOS:
        raise ValueError(f"a scenario family named {family.name!r} is already registered")
    SCENARIOS[family.name] = family
    return family


def scenario_family(name: str) -> ScenarioFamily:
    """The registered family called `name`."""
    if name not in SCENARIOS:
        raise ValueError(f"scenario must be one of {list(SCENARIOS)}, got {name!r}")
    return SCENARIOS[name]


register(PaperScenario())
register(RandomScenario())

__all__ = [
    "ARENA_MARGIN", "Route", "SCENARIOS", "Scenario", "ScenarioFamily", "arena_around", "initial_poses",
    "register", "scenario_family",
]
