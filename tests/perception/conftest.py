"""Session-scoped synthetic data for the perception tests (made once: ray casting and rendering cost seconds)."""

from __future__ import annotations

import pytest

from .scenes import tabletop_scene
from .synthetic import lift_carry_place


@pytest.fixture(scope="session")
def scene():
    return tabletop_scene()


@pytest.fixture(scope="session")
def motion():
    return lift_carry_place()


@pytest.fixture(scope="session")
def sim_worlds():
    """One simulated robot scene per task, built on first use (seconds each)."""
    sim_world = pytest.importorskip("sm_robot.sim.world", reason="the robot simulator (sm_robot.sim.world) is absent")
    cache: dict = {}

    def get(task: str):
        if task not in cache:
            # SimWorld's renders hide robosuite's grip-site marker (site group 1) as a depth camera would not see it
            cache[task] = sim_world.SimWorld(task, seed=0)
        return cache[task]

    return get
