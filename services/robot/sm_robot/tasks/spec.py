"""Task files: objects, receptacles, a seeded layout sampler, the demonstrated sequence and success predicates.

A task is data, not code. Any YAML (or JSON) file with the schema below loads with ``load_task(path_or_name)``;
the three paper tasks ship next to this module. Positions are in the robot base frame, metres; ``x`` points away
from the robot, ``z`` up. Heights are relative to the table surface.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

TASKS_DIR = Path(__file__).resolve().parent

# robosuite's own object models, and the primitives we can colour freely.
XmlKind = Literal["lemon", "can", "bottle", "milk", "bread", "cereal"]
PrimitiveKind = Literal["box", "ball", "cylinder"]
Rgba = list[float]


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ObjectSpec(_Spec):
    """A graspable object. Primitives need ``size`` (box: half extents; ball: [radius]; cylinder: [radius, half h])."""

    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    kind: XmlKind | PrimitiveKind
    category: str
    look: str = Field(description="what a classical vision system sees: colour and shape, e.g. 'red sphere'")
    rgba: Rgba | None = Field(default=None, min_length=4, max_length=4)
    size: list[float] | None = None
    density: float = 300.0

    @model_validator(mode="after")
    def _primitive_has_size(self) -> ObjectSpec:
        need = {"box": 3, "ball": 1, "cylinder": 2}.get(self.kind)
        if need is not None and (self.size is None or len(self.size) != need):
            raise ValueError(f"object {self.name!r}: a {self.kind} needs size with {need} values")
        if need is not None and self.rgba is None:
            raise ValueError(f"object {self.name!r}: a primitive needs an rgba colour")
        return self


class ReceptacleSpec(_Spec):
    """A fixed container: an open box (bin/basket/bowl) or a flat plate/spot with a low rim.

    ``size`` is the inner extent (x, y) and the wall height, metres. The opening volume used by the success
    predicate is the inner footprint from the floor up to ``wall height + success.volume_margin_z``.
    """

    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    kind: Literal["bin", "basket", "bowl", "plate", "spot"]
    look: str
    rgba: Rgba = Field(min_length=4, max_length=4)
    size: list[float] = Field(min_length=3, max_length=3)
    anchor: list[float] = Field(min_length=2, max_length=2, description="nominal centre (x, y), base frame, m")

    @field_validator("size")
    @classmethod
    def _positive(cls, v: list[float]) -> list[float]:
        if any(s <= 0 for s in v):
            raise ValueError("receptacle size must be positive")
        return v


class Layout(_Spec):
    """Seeded sampler: receptacles jitter around their anchors, objects sample uniformly in ``region``.

    Objects keep ``min_gap`` between footprints (and from receptacles) and stay within ``reach`` of the base.
    """

    region_x: list[float] = Field(min_length=2, max_length=2)
    region_y: list[float] = Field(min_length=2, max_length=2)
    receptacle_jitter: float = Field(default=0.03, ge=0)
    min_gap: float = Field(default=0.04, ge=0)
    reach: float = Field(default=0.70, gt=0, description="max horizontal distance of any centre from the base, m")
    yaw: bool = Field(default=True, description="random yaw for objects")
    robot_seed_offset: int = 0
    demo_seed_offset: int = 100_000


class SequenceStep(_Spec):
    object: str
    destination: str


class SuccessSpec(_Spec):
    """Subtask success: the object's centre is inside the destination volume and it is at rest."""

    volume_margin_xy: float = Field(default=0.0, description="grows (+) or shrinks (-) the footprint, m")
    volume_margin_z: float = Field(default=0.10, ge=0, description="height above the walls still counted, m")
    rest_speed: float = Field(default=0.02, gt=0, description="max linear speed at rest, m/s")


class Scene(_Spec):
    table_rgba: Rgba = Field(min_length=4, max_length=4)


class TaskSpec(_Spec):
    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    title: str
    description: str = ""
    objects: list[ObjectSpec] = Field(min_length=1)
    receptacles: list[ReceptacleSpec] = Field(min_length=1)
    layout: Layout
    sequence: list[SequenceStep] = Field(min_length=1)
    success: SuccessSpec = SuccessSpec()
    robot_scene: Scene
    demo_scene: Scene

    @model_validator(mode="after")
    def _consistent(self) -> TaskSpec:
        names = [o.name for o in self.objects] + [r.name for r in self.receptacles]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"names must be unique, repeated: {sorted(dup)}")
        objects, places = {o.name for o in self.objects}, set(names)
        for i, step in enumerate(self.sequence):
            if step.object not in objects:
                raise ValueError(f"sequence[{i}].object {step.object!r} is not an object of the task")
            if step.destination not in places or step.destination == step.object:
                raise ValueError(f"sequence[{i}].destination {step.destination!r} is not a receptacle of the task")
        return self

    def object(self, name: str) -> ObjectSpec:
        return next(o for o in self.objects if o.name == name)

    def receptacle(self, name: str) -> ReceptacleSpec:
        return next(r for r in self.receptacles if r.name == name)

    def scene_seed(self, seed: int, scene: str) -> int:
        return seed + (self.layout.demo_seed_offset if scene == "demo" else self.layout.robot_seed_offset)


def task_names() -> list[str]:
    return sorted(p.stem for p in TASKS_DIR.glob("*.yaml"))


def load_task(name_or_path: str | Path) -> TaskSpec:
    """A task by bundled name (``meal_prep``) or from any YAML/JSON file path. Raises ValueError when invalid."""
    path = Path(name_or_path)
    try:
        if not path.suffix and not path.exists():
            path = TASKS_DIR / f"{name_or_path}.yaml"
        found = path.is_file()
    except OSError:  # a name the file system cannot even look up (too long, say)
        found = False
    if not found:
        raise ValueError(f"unknown task {str(name_or_path)[:200]!r}: bundled tasks are {task_names()}")
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"task file {path} cannot be read: {exc}") from exc
    except yaml.YAMLError as exc:
        raise ValueError(f"task file {path} is not valid YAML: {exc}") from exc
    return TaskSpec.model_validate(data)


def footprint_radius(obj: ObjectSpec) -> float:
    """Horizontal radius of an object's footprint, m (robosuite models measured from their meshes)."""
    xml = {"lemon": 0.0375, "can": 0.025, "bottle": 0.026, "milk": 0.03, "bread": 0.045, "cereal": 0.055}
    if obj.kind in xml:
        return xml[obj.kind]
    assert obj.size is not None
    return float(np.hypot(obj.size[0], obj.size[1])) if obj.kind == "box" else float(obj.size[0])
