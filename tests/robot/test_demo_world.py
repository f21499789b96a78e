"""Where the demo renderer sets objects down in a receptacle (the simulator's demo scene, MuJoCo)."""

from __future__ import annotations

import numpy as np
import pytest
from sm_robot.demo.world import PLACE_CLEARANCE, SimDemoWorld
from sm_robot.tasks.spec import footprint_radius


@pytest.fixture(scope="module")
def world() -> SimDemoWorld:
    return SimDemoWorld("meal_prep", 0)


def test_a_receptacle_keeps_room_for_the_objects_still_to_come(world):
    """Meal Prep's bin takes the cereal box, then the loaf: the box set in the middle left the loaf no room (the
    first renderer then set the loaf on the box, a stack the task never asked for). With the loaf still to come the
    box goes to one side, and the loaf rests on the floor beside it, each footprint clear of the other's."""
    task = world.sim.task
    cereal = world.place_position("cereal", "snack_bin", {}, ["bread"])
    bread = world.place_position("bread", "snack_bin", {"cereal": cereal})
    alone = world.place_position("bread", "snack_bin", {})
    assert bread[2] == pytest.approx(alone[2])  # on the floor, not on the box
    r_c, r_b = footprint_radius(task.object("cereal")), footprint_radius(task.object("bread"))
    assert float(np.hypot(*(bread[:2] - cereal[:2]))) >= r_c + r_b + PLACE_CLEARANCE - 1e-9
    centre, _ = world.sim.object_pose("snack_bin")
    half = np.asarray(task.receptacle("snack_bin").size[:2]) / 2
    for p, r in ((cereal, r_c), (bread, r_b)):
        assert np.all(np.abs(p[:2] - centre[:2]) <= half - r + 1e-9)


def test_no_room_on_a_floor_is_an_error_not_a_stack(world):
    cereal = world.place_position("cereal", "snack_bin", {})  # the middle: nothing is said to come
    with pytest.raises(ValueError, match="no room"):
        world.place_position("bread", "snack_bin", {"cereal": cereal})
