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

    def render_rgb(self) -> np.ndarray:
        return self.sim.render_rgb()

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        return self.sim.object_pose(name)

    def set_object_pose(self, name: str, pos: np.ndarray, quat: np.ndarray) -> None:
        self.sim.set_object_pose(name, pos, quat)

    def place_position(self, obj: str, destination: str, occupied: list[np.ndarray]) -> np.ndarray:
        """A resting centre for `obj` on the destination's floor, as central as the objects already there allow."""
        task = self.sim.task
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
                return p
        return np.array([centre[0], centre[1], z + max((o[2] for o in occupied), default=z) - z + 2 * r])
