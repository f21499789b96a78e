"""The one error type of the geometry layer: a stable code the coordinator maps to retry or fail."""

from __future__ import annotations

from typing import Any, Literal

TrajectoryErrorCode = Literal["track_lost", "depth_invalid", "path_infeasible", "bad_input"]


class TrajectoryError(Exception):
    """The imagined video could not be turned into a safe path.

    ``code`` is one of:
    - ``track_lost``: too few frames of the track are valid; retry the subtask with a new imagination;
    - ``depth_invalid``: depth is invalid at every waypoint;
    - ``path_infeasible``: the refined path still collides or leaves the workspace; it is never sent to the robot;
    - ``bad_input``: inconsistent arguments (a caller bug, not a property of the scene).
    """

    def __init__(self, code: TrajectoryErrorCode, message: str, details: dict[str, Any] | None = None) -> None:
        super().__init__(f"{code}: {message}")
        self.code: TrajectoryErrorCode = code
        self.message = message
        self.details: dict[str, Any] = details or {}
