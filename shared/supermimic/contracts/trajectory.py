"""Trajectory contracts: sparse 3D paths with their frame."""

from __future__ import annotations

from pydantic import Field

from .common import Contract, FrameName, Vec3


class Trajectory3D(Contract):
    """A sparse 3D path. ``frame_indices[i]`` is the imagined-video frame that ``points[i]`` came from."""

    frame: FrameName
    units: str = "m"
    points: list[Vec3]
    frame_indices: list[int] = Field(default_factory=list)
