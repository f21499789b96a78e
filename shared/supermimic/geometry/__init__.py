"""Geometry of the FDP and the Action Executor: imagined 2D track -> RDP waypoints -> metric 3D -> refined path ->
pick-and-place command. Plain functions on numpy arrays; no HTTP, no Redis.

The coordinator's loop makes one call, :func:`trajectory_from_imagination`, and stores ``plan.artifacts`` (JSON) and
:func:`overlay_png` (PNG) as job artifacts.
"""

from .errors import TrajectoryError, TrajectoryErrorCode
from .pipeline import TrajectoryParams, TrajectoryPlan, overlay_png, trajectory_from_imagination
from .rdp import rdp

__all__ = [
    "TrajectoryError",
    "TrajectoryErrorCode",
    "TrajectoryParams",
    "TrajectoryPlan",
    "overlay_png",
    "rdp",
    "trajectory_from_imagination",
]
