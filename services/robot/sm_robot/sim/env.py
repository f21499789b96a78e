"""The robosuite environment: an xArm7 with its gripper at a table, the task's objects and fixed receptacles, and a
fixed front-top RGB-D camera. Only model building lives here; `sm_robot.sim.world.SimWorld` drives it.

World frame is robosuite's (table centre at the origin, table top at ``TABLE_TOP_Z``); task positions are in the
robot base frame and converted by SimWorld.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
from robosuite.controllers import load_composite_controller_config
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.objects import (
    BallObject,
    BottleObject,
    BoxObject,
    BreadObject,
    CanObject,
    CerealObject,
    CylinderObject,
    LemonObject,
    MilkObject,
)
from robosuite.models.tasks import ManipulationTask
from sm_robot.tasks.spec import ObjectSpec, ReceptacleSpec, TaskSpec

TABLE_FULL_SIZE = (0.9, 1.2, 0.05)
TABLE_TOP_Z = 0.8
CAMERA_NAME = "femto"
CONTROL_FREQ = 20  # Hz; 25 physics steps of 2 ms per control step
WALL_T = 0.008  # receptacle wall thickness, m

_XML_OBJECTS = {
    "lemon": LemonObject, "can": CanObject, "bottle": BottleObject, "milk": MilkObject, "bread": BreadObject,
    "cereal": CerealObject,
}


def _s(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def make_object(spec: ObjectSpec):
    if spec.kind in _XML_OBJECTS:
        return _XML_OBJECTS[spec.kind](name=spec.name)
    common = dict(name=spec.name, rgba=spec.rgba, density=spec.density, friction=(1.5, 0.01, 0.001), solref=(0.01, 1))
    if spec.kind == "box":
        return BoxObject(size=spec.size, **common)
    if spec.kind == "ball":
        return BallObject(size=spec.size, **common)
    return CylinderObject(size=spec.size, **common)


def receptacle_element(spec: ReceptacleSpec) -> ET.Element:
    """A fixed open box (floor + four walls) or a plate (floor + low rim), body origin at the floor's top centre."""
    sx, sy, h = spec.size
    body = ET.Element("body", name=spec.name, pos="0 0 0")
    # condim 6 with rolling friction: the floors are flat, so without rolling resistance a lemon or ball rolls on
    # across them for seconds (a real bowl's curve stops it).
    geom = dict(type="box", rgba=_s(spec.rgba), friction="1 0.005 0.003", condim="6", group="1")
    floor_t = 0.006
    ET.SubElement(body, "geom", name=f"{spec.name}_floor", pos=_s([0, 0, -floor_t / 2]),
                  size=_s([sx / 2 + WALL_T, sy / 2 + WALL_T, floor_t / 2]), **geom)
    for i, (px, py, hx, hy) in enumerate([
        (sx / 2 + WALL_T / 2, 0, WALL_T / 2, sy / 2 + WALL_T), (-sx / 2 - WALL_T / 2, 0, WALL_T / 2, sy / 2 + WALL_T),
        (0, sy / 2 + WALL_T / 2, sx / 2, WALL_T / 2), (0, -sy / 2 - WALL_T / 2, sx / 2, WALL_T / 2),
    ]):
        ET.SubElement(body, "geom", name=f"{spec.name}_wall{i}", pos=_s([px, py, h / 2]), size=_s([hx, hy, h / 2]),
                      **geom)
    return body


class TabletopEnv(ManipulationEnv):
    """robosuite env for one task: built once, re-laid-out by SimWorld (``hard_reset=False`` keeps renders valid)."""

    def __init__(self, task: TaskSpec, table_rgba, camera: dict, **kwargs):
        self.task_spec, self.table_rgba, self.camera_spec = task, table_rgba, camera
        controller = load_composite_controller_config(controller="BASIC", robot="XArm7")
        super().__init__(
            robots="XArm7", gripper_types="default", controller_configs=controller, initialization_noise=None,
            use_camera_obs=False, has_renderer=False, has_offscreen_renderer=False, control_freq=CONTROL_FREQ,
            horizon=10**9, ignore_done=True, hard_reset=False, lite_physics=True, **kwargs,
        )

    def _load_model(self):
        super()._load_model()
        xpos = self.robots[0].robot_model.base_xpos_offset["table"](TABLE_FULL_SIZE[0])
        self.robots[0].robot_model.set_base_xpos(xpos)
        arena = TableArena(table_full_size=TABLE_FULL_SIZE, table_friction=(1, 0.005, 0.0001),
                           table_offset=(0, 0, TABLE_TOP_Z))
        arena.set_origin([0, 0, 0])
        arena.table_visual.attrib.pop("material", None)
        arena.table_visual.set("rgba", _s(self.table_rgba))
        for leg in arena.table_legs_visual:
            leg.set("rgba", _s(self.table_rgba))
        cam = self.camera_spec
        arena.set_camera(CAMERA_NAME, cam["pos"], cam["quat_wxyz"], camera_attribs={"fovy": f"{cam['fovy']:.6g}"})
        for rec in self.task_spec.receptacles:
            arena.worldbody.append(receptacle_element(rec))
        self.sim_objects = {o.name: make_object(o) for o in self.task_spec.objects}
        self.model = ManipulationTask(mujoco_arena=arena, mujoco_robots=[r.robot_model for r in self.robots],
                                      mujoco_objects=list(self.sim_objects.values()))

    def _setup_references(self):
        super()._setup_references()

    def _reset_internal(self):
        super()._reset_internal()
        # SimWorld places objects and receptacles after reset; park objects apart so nothing starts overlapping.
        for i, obj in enumerate(self.sim_objects.values()):
            self.sim.data.set_joint_qpos(obj.joints[0], np.array([0.3, -0.5 + 0.15 * i, TABLE_TOP_Z + 0.1, 1, 0, 0, 0]))

    def reward(self, action=None):
        return 0.0

    def _check_success(self):
        return False
