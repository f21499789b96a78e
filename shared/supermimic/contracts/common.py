"""Primitive contract types: blobs, masks, cameras, frames and errors.

Every 3D quantity names its frame (``camera`` or ``base``) and is in metres. Pixels follow OpenCV: (u, v) with u to
the right and v down; a pixel's centre is at (u + 0.5, v + 0.5) in continuous image coordinates.
"""

from __future__ import annotations

import base64
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Quat = Annotated[list[float], Field(min_length=4, max_length=4, description="unit quaternion, (x, y, z, w) order")]
BoxPx = Annotated[list[float], Field(min_length=4, max_length=4, description="(u0, v0, u1, v1) pixels, u1/v1 exclusive")]
FrameName = Literal["camera", "base"]


class Contract(BaseModel):
    """Base for every wire model: unknown fields are rejected so a client typo is a 422, not silence."""

    model_config = ConfigDict(extra="forbid", frozen=False, protected_namespaces=())


class Blob(Contract):
    """Binary payload carried inline as base64, or by reference to the artifact store.

    Exactly one of ``data`` and ``uri`` is set. ``media_type`` says how to decode it: ``image/png``,
    ``video/mp4``, ``application/x-png-frames`` (a ZIP of PNGs), ``application/x-npz``.
    """

    media_type: str
    data: str | None = Field(default=None, description="standard base64, no line breaks")
    uri: str | None = Field(default=None, description="artifact-store URI (file://... or s3://...)")

    @model_validator(mode="after")
    def _one_source(self) -> Blob:
        if (self.data is None) == (self.uri is None):
            raise ValueError("exactly one of 'data' and 'uri' must be set")
        return self

    @classmethod
    def from_bytes(cls, payload: bytes, media_type: str) -> Blob:
        return cls(media_type=media_type, data=base64.b64encode(payload).decode("ascii"))

    def to_bytes(self) -> bytes:
        """Inline payload bytes. A ``uri`` blob must be resolved through ``supermimic.artifacts`` first."""
        if self.data is None:
            raise ValueError(f"blob is stored by reference ({self.uri}); resolve it with the artifact store")
        try:
            return base64.b64decode(self.data, validate=True)
        except ValueError as exc:
            raise ValueError(f"blob data is not valid base64: {exc}") from exc


class MaskRLE(Contract):
    """Binary mask as uncompressed run-length encoding in row-major (C) order.

    ``counts`` alternate background/foreground run lengths starting with background (possibly 0).
    """

    size: Annotated[list[int], Field(min_length=2, max_length=2, description="(height, width)")]
    counts: list[int]

    @field_validator("counts")
    @classmethod
    def _non_negative(cls, counts: list[int]) -> list[int]:
        if any(c < 0 for c in counts):
            raise ValueError("run lengths must be non-negative")
        return counts


class CameraIntrinsics(Contract):
    """Pinhole intrinsics K in OpenCV convention, for an image of ``width`` x ``height`` pixels."""

    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float
    width: int = Field(gt=0)
    height: int = Field(gt=0)

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


class Transform(Contract):
    """Rigid transform as a 4x4 row-major homogeneous matrix. ``T_base_cam`` maps camera points to the base frame."""

    matrix: Annotated[list[list[float]], Field(min_length=4, max_length=4)]
    parent: FrameName = "base"
    child: FrameName = "camera"

    @field_validator("matrix")
    @classmethod
    def _homogeneous(cls, m: list[list[float]]) -> list[list[float]]:
        if any(len(row) != 4 for row in m):
            raise ValueError("transform must be 4x4")
        a = np.asarray(m, dtype=float)
        if not np.allclose(a[3], [0, 0, 0, 1], atol=1e-6):
            raise ValueError("last row of a homogeneous transform must be [0, 0, 0, 1]")
        r = a[:3, :3]
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-4):
            raise ValueError("rotation block is not orthonormal")
        return m

    def as_array(self) -> np.ndarray:
        return np.asarray(self.matrix, dtype=float)

    @classmethod
    def from_array(cls, a: np.ndarray, parent: FrameName = "base", child: FrameName = "camera") -> Transform:
        return cls(matrix=np.asarray(a, dtype=float).tolist(), parent=parent, child=child)


class Box3D(Contract):
    """Axis-aligned box in a named frame, metres."""

    frame: FrameName = "base"
    min: Vec3
    max: Vec3

    def contains(self, p: np.ndarray | list[float], margin: float = 0.0) -> bool:
        q = np.asarray(p, dtype=float)
        return bool(np.all(q >= np.asarray(self.min) - margin) and np.all(q <= np.asarray(self.max) + margin))


class ErrorBody(Contract):
    """Every error answer of every service: a stable machine code, a human message and optional details."""

    code: str
    message: str
    details: dict[str, Any] = Field(default_factory=dict)


Setting = Literal["short_language", "video", "video_constraints", "skill_generalization"]
Ablation = Literal["no_fdp", "no_path_guidance", "no_hit", "no_parsing"]
