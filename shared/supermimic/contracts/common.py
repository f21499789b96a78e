"""Primitive contract types: blobs, masks, cameras, frames and errors.

Every 3D quantity names its frame (``camera`` or ``base``) and is in metres. Pixels follow OpenCV: (u, v) with u to
the right and v down; a pixel's centre is at (u + 0.5, v + 0.5) in continuous image coordinates.
"""

from __future__ import annotations

import base64
import functools
import types
import typing
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Quat = Annotated[list[float], Field(min_length=4, max_length=4, description="unit quaternion, (x, y, z, w) order")]
BoxPx = Annotated[list[float], Field(min_length=4, max_length=4, description="(u0, v0, u1, v1) pixels, u1/v1 exclusive")]
FrameName = Literal["camera", "base"]
MAX_SIDE_PX = 100_000  # no image or video side is larger
MAX_FRAME_INDEX = 10_000_000  # nor any video longer, in frames
MAX_SEED = 2**32 - 1  # seeds feed numpy's generators
BASE64 = r"^(?:[A-Za-z0-9+/]{4})*(?:[A-Za-z0-9+/]{2}==|[A-Za-z0-9+/]{3}=)?$"  # standard, padded, no line breaks


class Contract(BaseModel):
    """Base for every wire model: unknown fields are rejected so a client typo is a 422, not silence; and a value
    must have the JSON type the published schema gives its field (pydantic alone would read ``true`` or ``"5"`` as a
    number and ``0`` as a boolean)."""

    model_config = ConfigDict(extra="forbid", frozen=False, protected_namespaces=())

    @model_validator(mode="before")
    @classmethod
    def _json_types(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for name, kind in _field_kinds(cls).items():
                if name in data and not _conforms(data[name], kind):
                    raise ValueError(f"{name}: expected {_describe(kind)}")
        return data


# A field's JSON kind: "number", "integer", "boolean", "string", ("array", kind); fields of other types (models,
# literals, mappings, mixed unions) are left to pydantic.
_Kind = Any
_SCALARS: dict[Any, str] = {float: "number", int: "integer", bool: "boolean", str: "string"}


def _kind(tp: Any) -> _Kind | None:
    if tp in _SCALARS:
        return _SCALARS[tp]
    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        return _kind(typing.get_args(tp)[0])
    if origin is list:
        inner = _kind(typing.get_args(tp)[0]) if typing.get_args(tp) else None
        return ("array", inner) if inner is not None else None
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return _kind(args[0]) if len(args) == 1 else None
    return None


@functools.cache
def _field_kinds(model: type[BaseModel]) -> dict[str, _Kind]:
    kinds = {name: _kind(f.annotation) for name, f in model.model_fields.items()}
    return {name: k for name, k in kinds.items() if k is not None}


def _conforms(value: Any, kind: _Kind) -> bool:
    if value is None:
        return True  # optional or not, pydantic judges None
    if isinstance(kind, tuple):
        return not isinstance(value, (list, tuple)) or all(_conforms(v, kind[1]) for v in value)
    is_bool = isinstance(value, (bool, np.bool_))
    if kind == "boolean":
        return is_bool or not isinstance(value, (int, float, str, np.number))
    if kind in ("number", "integer"):
        return not is_bool and not isinstance(value, str)
    return not isinstance(value, (bool, int, float, np.number))  # a string


def _describe(kind: _Kind) -> str:
    return f"an array of {_describe(kind[1])}s" if isinstance(kind, tuple) else f"a JSON {kind}"


class Blob(Contract):
    """Binary payload carried inline as base64, or by reference to the artifact store.

    Exactly one of ``data`` and ``uri`` is set. ``media_type`` says how to decode it: ``image/png``,
    ``video/mp4``, ``application/x-png-frames`` (a ZIP of PNGs), ``application/x-npz``.
    """

    model_config = ConfigDict(json_schema_extra={"oneOf": [
        {"required": ["data"], "properties": {"data": {"type": "string"}}},
        {"required": ["uri"], "properties": {"uri": {"type": "string"}}},
    ]})

    media_type: str = Field(min_length=1, max_length=100)
    data: str | None = Field(default=None, pattern=BASE64, description="standard base64, no line breaks")
    uri: str | None = Field(default=None, pattern=r"^(file|s3)://\S+$", max_length=4096,
                            description="artifact-store URI (file://... or s3://...); a service reads file:// URIs "
                                        "only inside the folders SM_BLOB_ROOTS names")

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

    matrix: Annotated[list[Annotated[list[float], Field(min_length=4, max_length=4)]], Field(min_length=4, max_length=4)]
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
