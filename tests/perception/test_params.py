"""The algorithms' parameter objects are the single source of perception's tuning defaults."""

from __future__ import annotations

import dataclasses

from sm_perception.algorithms.table import TabletopParams
from sm_perception.backends.reference import TabletopObjects
from sm_perception.settings import Settings


def test_default_settings_build_the_default_tabletop_params() -> None:
    assert TabletopObjects(Settings()).params == TabletopParams()


def test_a_setting_reaches_its_parameter() -> None:
    params = TabletopObjects(Settings(cluster_eps_m=0.031, cloud_stride=3)).params
    assert params == dataclasses.replace(TabletopParams(), eps=0.031, stride=3)
