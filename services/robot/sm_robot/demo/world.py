"""The simulator's demo scene, seen through the small `DemoWorld` interface the renderer needs."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sm_robot.tasks.spec import TaskSpec, footprint_radius

PLACE_CLEARANCE = 0.004  # gap kept between objects resting in one receptacle, and above its floor, m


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

    def place_position(self, obj: str, destination: str, occupied: list[np.ndarray]) -> np.ndarray:
        """A resting centre for `obj` on the destination's floor, as central as the objects already there allow."""
        task = self.sim.task
        if destination not in {r.name for r in task.receptacles}:
            self._planned[obj] = self._on_top_of(obj, destination)
            return self._planned[obj]
        rec = task.receptacle(destination)
        centre, _ = self.sim.object_pose(destination)  # the body origin is the floor's top centre
        r = footprint_radius(task.object(obj))
        z = centre[2] + self.sim.object_bottom(obj) + PLACE_CLEARANCE
        hx, hy = max(0.0, rec.size[0] / 2 - r), max(0.0, rec.size[1] / 2 - r)
        # Candidate spots from the centre outward on a 1 cm grid; the first clear of every resting object wins.
        gx, gy = np.meshgrid(np.arange(-hx, hx + 1e-9, 0.01), np.arange(-hy, hy + 1e-9, 0.01))
        cand = np.stack([gx.ravel(), gy.ravel()], axis=1)
        cand = cand[np.argsort(np.hypot(cand[:, 0], cand[:, 1]), kind="stable")]
        for dx, dy in cand:
            p = np.array([centre[0] + dx, centre[1] + dy, z])
            if all(np.hypot(*(p[:2] - o[:2])) >= 2 * r + PLACE_CLEARANCE for o in occupied):
                self._planned[obj] = p
                return p
        self._planned[obj] = np.array([centre[0], centre[1], z + max((o[2] for o in occupied), default=z) - z + 2 * r])
        return self._planned[obj]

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
