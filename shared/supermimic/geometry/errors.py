"""The one error type of the geometry layer. It is declared with the other codes in ``supermimic.contracts.errors``,
so the coordinator catches it by type and decides from its code's category without importing the geometry."""

from supermimic.contracts.errors import TrajectoryCode, TrajectoryError

TrajectoryErrorCode = TrajectoryCode

__all__ = ["TrajectoryError", "TrajectoryErrorCode"]
