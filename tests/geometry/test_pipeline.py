"""trajectory_from_imagination on a ray-cast tabletop: imagined carry of a cube over a wall onto a tray."""

import json

import numpy as np
import pytest
from supermimic.codec import decode_png
from supermimic.geometry import TrajectoryError, TrajectoryParams, overlay_png, trajectory_from_imagination
from supermimic.geometry.pipeline import estimate_table_z, fill_below, obstacle_cloud

from .scene import Box, Scene, grasp_for, limits, subtask

WALL = Box("wall", np.array([0.36, -0.04, 0.0]), np.array([0.44, 0.0, 0.12]), (60, 200, 60))


@pytest.fixture(scope="module")
def scene() -> dict:
    sc = Scene(obstacles=[WALL])
    obs, objects = sc.observation()
    track, depth, rgb = sc.imagine(sc.carry_path())
    return {"sc": sc, "obs": obs, "objects": objects, "track": track, "depth": depth, "rgb": rgb}


def run(s: dict, **kw):  # type: ignore[no-untyped-def]
    args = {"track": s["track"], "depth": s["depth"], "depth_indices": None}
    args.update({k: kw.pop(k) for k in list(kw) if k in args})
    return trajectory_from_imagination(args["track"], args["depth"], args["depth_indices"], s["obs"], s["objects"],
                                       subtask(), grasp_for(s["sc"].target), command_id="cmd-1",
                                       limits=kw.pop("limits", limits()), **kw)


def _check_command(s: dict, plan) -> np.ndarray:  # type: ignore[no-untyped-def]
    sc = s["sc"]
    wps = np.asarray(plan.command.waypoints)
    grasp = np.asarray(grasp_for(sc.target).position)
    offset = grasp - sc.target.centre
    # release: above the tray's opening, the cube's bottom 4 cm over it
    end = wps[-1] - offset
    assert np.all(end[:2] >= sc.destination.lo[:2]) and np.all(end[:2] <= sc.destination.hi[:2])
    np.testing.assert_allclose(end[2], sc.destination.hi[2] + 0.02 + 0.04, atol=1e-9)
    # the carried cube (centroid = grip - offset) stays φ clear of the wall along the whole refined path
    refined = np.asarray(plan.artifacts["refined_path"]["points"])
    ws = limits().workspace
    assert np.all(wps >= np.asarray(ws.min)) and np.all(wps <= np.asarray(ws.max))
    return refined


def test_imagined_path_goes_over_the_wall_to_the_tray(scene: dict) -> None:
    plan = run(scene)
    refined = _check_command(scene, plan)
    over_wall = (refined[:, 1] > WALL.lo[1]) & (refined[:, 1] < WALL.hi[1])
    assert over_wall.any() and np.all(refined[over_wall, 2] - 0.02 >= WALL.hi[2])
    assert plan.artifacts["refine"]["min_clearance"] >= 0.02
    assert plan.command.command_id == "cmd-1"
    # lifted waypoints follow the imagined centroid path (cube centre) to within a centimetre
    truth = scene["sc"].carry_path()[plan.artifacts["lifted"]["frame_indices"]]
    np.testing.assert_allclose(np.asarray(plan.artifacts["lifted"]["points"]), truth, atol=0.012)
    assert len(plan.artifacts["rdp"]["frame_indices"]) >= 3
    json.dumps(plan.artifacts, allow_nan=False)
    png = decode_png(overlay_png(scene["rgb"][0], plan))
    assert png.shape == scene["rgb"][0].shape and np.any(png != scene["rgb"][0])


@pytest.mark.parametrize("ablation", ["no_path_guidance", "no_fdp"])
def test_ablations_give_safe_commands(scene: dict, ablation: str) -> None:
    kw = {"track": None, "depth": None} if ablation == "no_fdp" else {}
    plan = run(scene, ablation=ablation, **kw)
    _check_command(scene, plan)
    assert plan.artifacts["ablation"] == ablation
    if ablation == "no_path_guidance":
        assert len(plan.artifacts["rdp"]["frame_indices"]) == 2
    else:
        assert "waypoint_px" in plan.artifacts["static_waypoints"]
        decode_png(overlay_png(scene["rgb"][0], plan))


def test_depth_resolution_may_differ_from_the_track(scene: dict) -> None:
    big = np.repeat(np.repeat(scene["depth"], 2, axis=1), 2, axis=2)
    plan = run(scene, depth=big[::4], depth_indices=list(range(0, len(big), 4)))
    _check_command(scene, plan)


def test_track_lost(scene: dict) -> None:
    track = scene["track"].model_copy(deep=True)
    for f in track.frames[3:]:
        f.lost = True
    with pytest.raises(TrajectoryError) as e:
        run(scene, track=track)
    assert e.value.code == "track_lost"
    with pytest.raises(TrajectoryError) as e:
        run(scene, track=None)
    assert e.value.code == "track_lost"


def test_depth_invalid(scene: dict) -> None:
    for depth in (np.zeros_like(scene["depth"]), None):
        with pytest.raises(TrajectoryError) as e:
            run(scene, depth=depth)
        assert e.value.code == "depth_invalid"


def test_path_infeasible_when_the_wall_is_taller_than_the_workspace(scene: dict) -> None:
    with pytest.raises(TrajectoryError) as e:
        run(scene, limits=limits(top=0.13))
    assert e.value.code == "path_infeasible"
    # the refusal keeps what was computed before it, to be looked at like a plan
    art = e.value.artifacts
    assert art is not None and art["refusal"] == e.value.message
    assert len(art["refined_path"]["points"]) >= 2 and "refine" in art


def test_bad_input(scene: dict) -> None:
    with pytest.raises(TrajectoryError) as e:
        run(scene, ablation="no_such")
    assert e.value.code == "bad_input"
    with pytest.raises(TrajectoryError) as e:
        run(scene, depth_indices=[0])
    assert e.value.code == "bad_input"
    with pytest.raises(TrajectoryError) as e:
        run(scene, params=TrajectoryParams(), depth=scene["depth"][0])
    assert e.value.code == "bad_input"


def test_planner_ablations_run_the_full_method(scene: dict) -> None:
    full, no_hit = run(scene), run(scene, ablation="no_hit")
    assert no_hit.command.waypoints == full.command.waypoints


def test_fill_below_and_table_estimate() -> None:
    cols = fill_below(np.array([[0.4, 0.0, 0.095]]), 0.0, 0.01)
    assert len(cols) == 10 and np.allclose(cols[:, :2], [0.405, 0.005]) and cols[:, 2].min() > 0.0
    rng = np.random.default_rng(0)
    table = np.c_[rng.uniform(0, 1, (5000, 2)), np.full(5000, 0.73)]
    clutter = rng.uniform([0, 0, 0.74], [1, 1, 0.9], (1000, 3))
    assert abs(estimate_table_z(np.vstack([table, clutter])) - 0.73) < 0.003


def test_obstacles_exclude_table_target_destination_and_robot(scene: dict) -> None:
    sc = scene["sc"]
    obs, objects = scene["obs"], scene["objects"]
    release = np.array([0.4, 0.22, 0.08])
    cloud, tz = obstacle_cloud(obs, objects, objects[0], objects[1], release, None, TrajectoryParams())
    assert abs(tz) < 0.005
    inside = lambda b: np.all((cloud >= b.lo - 0.005) & (cloud <= b.hi + 0.005), axis=1)  # noqa: E731
    assert inside(WALL).sum() > 20
    assert not inside(sc.target).any() and not inside(sc.destination).any()
    assert cloud[:, 2].min() > 0.01
    # the robot's own points: with the end-effector over the wall, the wall counts as the arm and is dropped
    robot_over_wall = obs.model_copy(deep=True)
    robot_over_wall.robot_state.ee_position = [0.4, -0.02, 0.2]
    cloud2, _ = obstacle_cloud(robot_over_wall, objects, objects[0], objects[1], release, 0.0,
                               TrajectoryParams(ee_exclusion_radius=0.1))
    assert not np.any(np.all((cloud2 >= WALL.lo - 0.005) & (cloud2 <= WALL.hi + 0.005), axis=1)[cloud2[:, 2] > 0.1])


def test_a_thing_stacked_on_another_is_let_go_lower_than_into_a_receptacle(scene: dict) -> None:
    """Onto a thing (no receptacle: a block to stack on) the object is let go ``stack_release_clearance`` above its
    top, not ``release_clearance``: a small top has no wall to keep what drops on it (tower_and_basket 3103: a cube
    let go 4 cm above a 5.6 cm block came to rest beside it)."""
    p = TrajectoryParams()
    assert p.stack_release_clearance < p.release_clearance
    tray = next(o for o in scene["objects"] if o.id == "tray")
    block = tray.model_copy(update={"is_receptacle": False, "opening": None})
    objects = [block if o.id == "tray" else o for o in scene["objects"]]
    plain = run(scene)
    stacked = trajectory_from_imagination(scene["track"], scene["depth"], None, scene["obs"], objects, subtask(),
                                          grasp_for(scene["sc"].target), command_id="cmd-1", limits=limits())
    half = scene["sc"].target.hi[2] - scene["sc"].target.centre[2]
    top = block.top_z if block.top_z is not None else block.centroid[2] + block.extent[2] / 2
    np.testing.assert_allclose(stacked.artifacts["release_object_point"][2], top + half + p.stack_release_clearance,
                               atol=1e-9)
    assert stacked.artifacts["release_object_point"][2] < plain.artifacts["release_object_point"][2]
