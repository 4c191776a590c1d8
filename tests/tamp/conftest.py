"""Shared fixtures for the tamp tests: the shipped specs, planned once per session."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import pytest

from tamp.plan import PlanOutcome, plan_structure

SHIPPED = sorted(p.name for p in resources.files("specs").iterdir() if p.name.endswith(".yaml"))
"""File names of the shipped specs."""

REQUIRED_SHIPPED = ("sl_tower.yaml", "rect_stack_2.yaml", "rect_wall.yaml", "rect_pyramid.yaml")


def shipped_path(name: str) -> Path:
    return Path(str(resources.files("specs").joinpath(name)))


@pytest.fixture(scope="session")
def planned() -> dict[str, PlanOutcome]:
    """Plan every shipped spec once per test session (the library itself caches nothing)."""
    return {name: plan_structure(shipped_path(name)) for name in SHIPPED}
