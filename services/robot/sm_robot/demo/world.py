"""The simulator's demo scene, seen through the small `DemoWorld` interface the renderer needs."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sm_robot.tasks.spec import TaskSpec, footprint_radius

PLACE_CLEARANCE = 0.004  # gap kept between objects resting in one receptacle, and above its floor, m
PLACE_GRID_M = 0.01  # spacing of the candidate resting spots on a receptacle's floor, m


class SimDemoWorld:
    """`SimWorld(task, seed, scene="demo")`: the demo layout and table colour, the robot hidden."""

    def __init__(self, task: TaskSpec | str | Path, seed: int, width: int = 640, height: int = 480):
        from sm_robot.sim.world import SimWorld

        self.sim = SimWorld(task, seed=seed, scene="demo", width=width, height=height)
        k = self.sim.camera.K
        self.K = np.array([[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])
        self.T_base_cam = np.asarray(self.sim.camera.T_base_cam, float)
        # where each object rests after the moves planned so far: the renderer plans the whole hand path (calling
        # place_position once per move, in order) before it moves anything, so a stack's base is looked up here
        self._planned: dict[str, np.ndarray] = {}

    def render_rgb(self) -> np.ndarray:
        return self.sim.render_rgb()

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        return self.sim.object_pose(name)

    def set_object_pose(self, name: str, pos: np.ndarray, quat: np.ndarray) -> None:
        self.sim.set_object_pose(name, pos, quat)

    def place_position(self, obj: str, destination: str, occupied: dict[str, np.ndarray],
                       to_come: Sequence[str] = ()) -> np.ndarray:
        """A resting centre for `obj` on the destination's floor, clear of the objects resting there (`occupied`, name
        -> centre; each keeps its own footprint radius clear) and as central as they allow, while leaving room for
        the objects `to_come` to the same destination later in the demo. Raises ValueError when the floor has no
        clear spot: setting the object on top of another would show stacking where the task says the receptacle."""
        task = self.sim.task
        if destination not in {r.name for r in task.receptacles}:
            self._planned[obj] = self._on_top_of(obj, destination)
            return self._planned[obj]
        rest = [(np.asarray(c, float), footprint_radius(task.object(o))) for o, c in occupied.items()]
        spots = self._clear_spots(obj, destination, rest)
        if not spots:
            raise ValueError(f"no room for {obj!r} on {destination!r}'s floor beside {sorted(occupied)}")
        # the most central spot from which the objects still to come fit too, each at its own most central spot (the
        # way a person fills a bin: the cereal box to one side, so the loaf fits beside it); else the most central
        chosen = next((p for p in spots if self._all_fit(to_come, destination,
                                                         rest + [(p, footprint_radius(task.object(obj)))])), spots[0])
        self._planned[obj] = chosen
        return chosen

    def _clear_spots(self, obj: str, destination: str, rest: list[tuple[np.ndarray, float]]) -> list[np.ndarray]:
        """The centres on `destination`'s floor where `obj` lies inside it, clear of each resting (centre, radius),
        on a ``PLACE_GRID_M`` grid, most central first."""
        task = self.sim.task
        rec = task.receptacle(destination)
        centre, _ = self.sim.object_pose(destination)  # the body origin is the floor's top centre
        r = footprint_radius(task.object(obj))
        z = centre[2] + self.sim.object_bottom(obj) + PLACE_CLEARANCE
        hx, hy = max(0.0, rec.size[0] / 2 - r), max(0.0, rec.size[1] / 2 - r)
        gx, gy = np.meshgrid(np.arange(-hx, hx + 1e-9, PLACE_GRID_M), np.arange(-hy, hy + 1e-9, PLACE_GRID_M))
        cand = np.stack([gx.ravel(), gy.ravel()], axis=1)
        cand = cand[np.argsort(np.hypot(cand[:, 0], cand[:, 1]), kind="stable")]
        spots = (np.array([centre[0] + dx, centre[1] + dy, z]) for dx, dy in cand)
        return [p for p in spots if all(np.hypot(*(p[:2] - c[:2])) >= r + rc + PLACE_CLEARANCE for c, rc in rest)]

    def _all_fit(self, objs: Sequence[str], destination: str, rest: list[tuple[np.ndarray, float]]) -> bool:
        """Whether `objs`, placed in order each at its most central clear spot, all fit beside `rest`."""
        rest = list(rest)
        for o in objs:
            spots = self._clear_spots(o, destination, rest)
            if not spots:
                return False
            rest.append((spots[0], footprint_radius(self.sim.task.object(o))))
        return True

    def _on_top_of(self, obj: str, base: str) -> np.ndarray:
        """Stacking (the destination is another object): ``obj``'s centre resting on the middle of ``base``'s top.
        ``base`` is where the last planned move put it, else where the layout put it. Only primitives have a known
        top."""
        spec = self.sim.task.object(base)
        if spec.size is None or spec.kind not in ("box", "ball", "cylinder"):
            raise ValueError(f"cannot stack {obj!r} on {base!r}: only a box, ball or cylinder has a known top")
        half_h = {"box": spec.size[-1], "ball": spec.size[0], "cylinder": spec.size[-1]}[spec.kind]
        centre = self._planned.get(base)
        if centre is None:
            centre = self.sim.object_pose(base)[0]  # a primitive's body origin is its centre
        return np.array([centre[0], centre[1], centre[2] + half_h + self.sim.object_bottom(obj) + PLACE_CLEARANCE])
