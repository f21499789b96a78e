"""The perception backend Protocols, one per endpoint family, and the factory that picks a family per endpoint.

Every method takes and returns decoded arrays and contract models: HTTP and codecs stay in ``api.py``. Images are RGB
uint8 (H, W, 3), depth float32 metres (0 = invalid), masks bool (H, W), K the 3x3 intrinsics and T_base_cam 4x4.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from supermimic.contracts import GraspsResponse, ObjectsResponse, Track2D, WristTrack

from ..settings import ENDPOINTS, Settings


@runtime_checkable
class HandsBackend(Protocol):
    name: str

    def load(self) -> None: ...
    def warmup(self) -> None: ...
    def hands(self, frames: np.ndarray, fps: float) -> WristTrack:
        """The demonstrating hand per frame; raises ServiceError ``no_hand_detected`` if no frame has a hand."""
        ...


@runtime_checkable
class ObjectsBackend(Protocol):
    name: str

    def load(self) -> None: ...
    def warmup(self) -> None: ...
    def objects(
        self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray, queries: list[str] | None
    ) -> ObjectsResponse: ...


@runtime_checkable
class TrackBackend(Protocol):
    name: str

    def load(self) -> None: ...
    def warmup(self) -> None: ...
    def track(
        self, frames: np.ndarray, fps: float, mask: np.ndarray | None, box: list[float] | None, query: str | None
    ) -> Track2D: ...


@dataclass
class DepthResult:
    depth: np.ndarray  # (len(indices), H, W) float32 metres
    indices: list[int]
    scale: float | None = None
    shift: float | None = None


@runtime_checkable
class DepthBackend(Protocol):
    name: str

    def load(self) -> None: ...
    def warmup(self) -> None: ...
    def depth(
        self,
        frames: np.ndarray,
        K: np.ndarray,
        reference: np.ndarray | None,
        track: Track2D | None,
        indices: list[int],
    ) -> DepthResult: ...


@runtime_checkable
class GraspsBackend(Protocol):
    name: str

    def load(self) -> None: ...
    def warmup(self) -> None: ...
    def grasps(
        self,
        rgb: np.ndarray,
        depth: np.ndarray,
        K: np.ndarray,
        T_base_cam: np.ndarray,
        mask: np.ndarray,
        max_candidates: int,
        ee_quat: list[float] | None = None,
        receptacles: np.ndarray | None = None,
    ) -> GraspsResponse:
        """Candidates best first; ``ee_quat`` is the gripper's orientation now (x, y, z, w), base frame;
        ``receptacles`` (H, W bool), the pixels of the scene's receptacles, when the caller knows them."""
        ...


class Perception:
    """What the service plumbing loads: one backend per endpoint, loaded and warmed up together."""

    def __init__(self, hands: HandsBackend, objects: ObjectsBackend, track: TrackBackend, depth: DepthBackend,
                 grasps: GraspsBackend):
        self.hands, self.objects, self.track, self.depth, self.grasps = hands, objects, track, depth, grasps
        self.name = ",".join(f"{e}={getattr(self, e).name}" for e in ENDPOINTS)

    def _all(self) -> list:
        return [getattr(self, e) for e in ENDPOINTS]

    def load(self) -> None:
        for b in self._all():
            b.load()

    def warmup(self) -> None:
        for b in self._all():
            b.warmup()


def build_backends(settings: Settings) -> Perception:
    """The configured family per endpoint. A foundation backend with a missing checkpoint raises here, at start-up,
    with a message naming the setting; it never falls back to the reference family."""
    from . import foundation, reference

    families = {"reference": reference, "foundation": foundation}
    made = {e: getattr(families[settings.family(e)], f"make_{e}")(settings) for e in ENDPOINTS}
    return Perception(**made)
