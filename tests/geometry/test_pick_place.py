import numpy as np
from supermimic.contracts import GraspCandidate, GraspPose
from supermimic.geometry.pick_place import plan_pick_and_place, release_point

from .scene import Box, Scene, _appearance, render, scene_object

GRASP = GraspCandidate(position=[0.4, -0.2, 0.03], quat=[1.0, 0.0, 0.0, 0.0], width=0.04, quality=1.0,
                       approach=[0.0, 0.0, -1.0])


def test_gripper_keeps_the_grasp_offset_and_ends_at_release() -> None:
    obj = np.array([0.4, -0.2, 0.02])
    t = np.linspace(0, 1, 21)[:, None]
    path = obj + t * np.array([0.0, 0.4, 0.05])
    path[:, 2] += 0.2 * np.sin(np.pi * t[:, 0])
    release = path[-1] + [0.0, 0.0, 0.01] + [0.0, 0.0, 0.01]
    cmd = plan_pick_and_place(GRASP, path, release, 0.1, 0.12, command_id="c", object_point=obj, simplify_m=0.0)
    wps = np.asarray(cmd.waypoints)
    np.testing.assert_allclose(wps[-1], release)
    offset = np.asarray(GRASP.position) - obj
    body = path[-len(wps):-1] + offset
    np.testing.assert_allclose(wps[:-1], body)
    # only the leading points below the lift's top are dropped (the robot's vertical lift replaces them)
    dropped = path[: len(path) - len(wps)] + offset
    assert wps[0, 2] >= GRASP.position[2] + 0.12 and np.all(dropped[:, 2] < GRASP.position[2] + 0.12)
    assert cmd.grasp.quat == GRASP.quat and cmd.lift_height == 0.12 and cmd.approach_height == 0.1
    assert abs(cmd.grasp.width - 0.06) < 1e-9


def test_low_path_lowers_the_lift_and_width_is_capped() -> None:
    path = np.array([[0.4, -0.2, 0.02], [0.4, 0.0, 0.07], [0.4, 0.2, 0.04]])
    pose = GraspPose(position=[0.4, -0.2, 0.03], quat=[0, 0, 0, 1.0], width=0.2)
    cmd = plan_pick_and_place(pose, path, path[-1] + [0, 0, 0.01], 0.1, 0.12, command_id="c", max_gripper_width=0.085)
    assert abs(cmd.lift_height - 0.05) < 1e-9
    assert cmd.grasp.width == 0.085
    assert len(cmd.waypoints) == 2


def test_release_point_is_above_the_opening_and_inside_it() -> None:
    sc = Scene()
    _, ids, _ = render(sc.boxes(), sc.K, sc.T)
    tray = scene_object(sc.destination, ids, 1, receptacle=True)
    cube = scene_object(sc.target, ids, 0)
    r = release_point(tray, cube, 0.03, aim=np.array([0.9, 0.9, 0.5]))
    assert r[2] == sc.destination.hi[2] + 0.02 + 0.03
    assert np.all(r[:2] <= sc.destination.hi[:2] - 0.02 + 1e-9)
    np.testing.assert_allclose(release_point(tray, cube, 0.03)[:2], sc.destination.centre[:2])
    flat = scene_object(Box("shelf", sc.destination.lo, sc.destination.hi), ids, 1)
    assert release_point(flat, None, 0.0)[2] == sc.destination.hi[2]


def test_release_height_uses_the_rim_not_the_top_of_the_opening_volume() -> None:
    sc = Scene()
    _, ids, _ = render(sc.boxes(), sc.K, sc.T)
    tray = scene_object(sc.destination, ids, 1, receptacle=True)
    tall_opening = tray.model_copy(update={"opening": tray.opening.model_copy(update={"max": [*tray.opening.max[:2],
                                                                                               0.2]})})
    assert release_point(tall_opening, None, 0.03)[2] == sc.destination.hi[2] + 0.03


def _box_in_tray():
    """The test scene's tray and cube, and a narrow tall box standing in the middle of the tray:
    (tray, cube, box, the tray's centre, its rim's height)."""
    sc = Scene()
    _, ids, _ = render(sc.boxes(), sc.K, sc.T)
    tray = scene_object(sc.destination, ids, 1, receptacle=True)
    cube = scene_object(sc.target, ids, 0)
    centre = np.asarray(sc.destination.centre)
    rim = sc.destination.hi[2]
    box = cube.model_copy(update={"id": "box", "centroid": [centre[0], centre[1], rim],
                                  "extent": [0.02, 0.02, 0.12], "top_z": rim + 0.06})
    return tray, cube, box, centre, rim


def test_release_goes_beside_what_already_lies_in_the_receptacle() -> None:
    """A narrow box already stands in the middle of the bin: the next object is released beside it, at the rim's height, not
    on top of it; when the occupant fills the whole bin the release is above the occupant's top."""
    from supermimic.geometry.pick_place import occupants_of

    tray, cube, box, centre, rim = _box_in_tray()
    lo, hi = np.asarray(tray.opening.min), np.asarray(tray.opening.max)
    inner = hi[:2] - lo[:2]
    assert [o.id for o in occupants_of(tray, [cube, box, tray], exclude=[cube.id])] == ["box"]
    plain = release_point(tray, cube, 0.03)
    r = release_point(tray, cube, 0.03, occupants=[box])
    half = float(np.max(cube.extent[:2])) / 2
    gap = np.maximum(np.abs(r[:2] - centre[:2]) - np.asarray(box.extent[:2]) / 2, 0.0)
    assert np.max(gap) >= half - 1e-9  # the carried object's footprint clears the box's
    assert np.all(r[:2] >= lo[:2] + 0.02 + half - 1e-9) and np.all(r[:2] <= hi[:2] - 0.02 - half + 1e-9)
    assert r[2] == plain[2]  # beside it, so at the rim's height
    full = box.model_copy(update={"extent": [inner[0] + 0.05, inner[1] + 0.05, 0.12]})
    assert release_point(tray, cube, 0.03, occupants=[full])[2] == rim + 0.06 + cube.extent[2] / 2 + 0.03


def test_release_keeps_the_closed_fingers_off_what_lies_in_the_receptacle() -> None:
    """The fingers reach past the carried object along the closing line: a spot where the object clears the box
    standing in the bin may still close a finger on the box. With the hand's footprint (``hand_parts``), the
    release keeps the fingers clear of it too (tuning-block meal_prep 1006 and 1010: a finger 3-6 mm into the cereal
    box at the loaf's release, refused as path_infeasible)."""
    from supermimic.geometry.collision import GripperModel
    from supermimic.geometry.pick_place import hand_parts

    tray, cube, box, centre, _ = _box_in_tray()
    c = np.asarray(cube.centroid)
    # closing along the base frame's y (the grip frame's y; quat (1, 0, 0, 0) turns it about x: y stays the line)
    grasp = GRASP.model_copy(update={"position": c.tolist(), "width": float(cube.extent[1]) + 0.016})
    fingers = GripperModel().finger_boxes(grasp.width)
    [(hand, below)] = hand_parts(grasp, c, [fingers])
    assert hand[1] > cube.extent[1] / 2 + 0.01  # the fingers stand out along the closing line
    assert below > 0  # and reach below the object's centre
    def fingers_clear(r: np.ndarray) -> bool:
        gap = np.abs(r[:2] - centre[:2]) - np.asarray(box.extent[:2]) / 2
        return bool(gap[0] >= hand[0] - 1e-9 or gap[1] >= hand[1] - 1e-9)

    assert not fingers_clear(release_point(tray, cube, 0.03, occupants=[box]))  # the object's footprint alone
    assert fingers_clear(release_point(tray, cube, 0.03, occupants=[box], hand=[(hand, below)]))


def test_release_leaves_room_for_what_the_plan_brings_to_the_same_receptacle_later() -> None:
    """A narrow box released in the middle of the tray leaves no spot for the loaf that the plan puts in after it; with
    the loaf announced (``room_for``) the box goes to a wall and the loaf then fits beside it."""
    sc = Scene()
    _, ids, _ = render(sc.boxes(), sc.K, sc.T)
    tray = scene_object(sc.destination, ids, 1, receptacle=True)
    cube = scene_object(sc.target, ids, 0)
    lo, hi = np.asarray(tray.opening.min)[:2], np.asarray(tray.opening.max)[:2]
    box = cube.model_copy(update={"id": "box", "extent": [0.05, 0.08, 0.10]})
    loaf = cube.model_copy(update={"id": "loaf", "extent": [0.04, 0.04, 0.04]})

    def room_left(at: np.ndarray) -> float:
        """The most room the loaf's footprint keeps from the box's, anywhere in the opening less the margin."""
        lh, bh = np.asarray(loaf.extent[:2]) / 2, np.asarray(box.extent[:2]) / 2
        us, vs = (np.linspace(lo[k] + 0.02 + lh[k], hi[k] - 0.02 - lh[k], 41) for k in (0, 1))
        spots = np.stack(np.meshgrid(us, vs), axis=-1).reshape(-1, 2)
        gap = np.maximum(np.abs(spots - at[:2]) - bh - lh, -np.inf)
        return float(np.max(np.max(gap, axis=1)))

    plain = release_point(tray, box, 0.03)
    packed = release_point(tray, box, 0.03, room_for=[loaf])
    assert room_left(plain) < 0 <= room_left(packed) - 0.005
    half = np.asarray(box.extent[:2]) / 2
    assert np.all(packed[:2] >= lo + 0.02 + half - 1e-9) and np.all(packed[:2] <= hi - 0.02 - half + 1e-9)
    assert packed[2] == plain[2]


def test_a_small_plate_holding_a_cube_takes_the_next_one_beside_it_not_on_it() -> None:
    """irregular_traversal 1006 (the segments perception gave, base frame): a 17 cm plate holds a 6 cm cube near its
    middle; with the 2 cm wall margin no spot for the next 6 cm cube clears it, and the release stacked the orange
    cube on the red one (the verifier then failed it as resting on something). The margin gives way first: the cube
    goes beside the occupant, at the plate's height, and stays over the plate."""
    from supermimic.contracts import Box3D, SceneObject

    def seg(name, centre, extent, top, receptacle=False):
        c, e = np.asarray(centre), np.asarray(extent)
        opening = Box3D(min=[*(c[:2] - e[:2] / 2), top - 0.01], max=[*(c[:2] + e[:2] / 2), top]) if receptacle else None
        return SceneObject(id=name, mask={"size": [4, 4], "counts": [16]}, box=[0, 0, 1, 1], centroid=list(centre),
                           extent=list(extent), appearance=_appearance(), is_receptacle=receptacle, top_z=top,
                           opening=opening)

    plate = seg("cyan_plate", [0.414, -0.297, -0.101], [0.169, 0.166, 0.021], -0.091, receptacle=True)
    red = seg("red_cube", [0.405, -0.320, -0.085], [0.060, 0.062, 0.054], -0.058)
    orange = seg("orange_cube", [0.570, -0.209, -0.085], [0.059, 0.060, 0.054], -0.058)
    r = release_point(plate, orange, 0.03, aim=np.array([0.43, -0.31, 0.0]), occupants=[red])
    gap = np.abs(r[:2] - np.asarray(red.centroid[:2])) - (np.asarray(red.extent[:2]) + orange.extent[:2]) / 2
    assert np.max(gap) >= -1e-9  # the footprints do not overlap
    assert r[2] == -0.091 + orange.extent[2] / 2 + 0.03  # at the plate's height, not on the red cube
    lo, hi = np.asarray(plate.opening.min[:2]), np.asarray(plate.opening.max[:2])
    assert np.all(r[:2] >= lo) and np.all(r[:2] <= hi)  # its centre over the plate


def test_where_the_open_hand_finds_no_room_the_object_still_goes_beside_the_occupant_not_onto_it() -> None:
    """irregular_traversal 3503 (held out; the segments perception gave, base frame): a 13 cm opening holds a green
    cylinder, and no spot keeps the open fingers (6 cm either side of the cube along the closing line) off it. The
    search then took the spot overlapping the cylinder least, which still overlapped it by 2 mm, and released the cube
    over the cylinder's top: it fell onto the cylinder's edge and ended on the tray's wall. The hand's footprint gives
    way to the cube's own first: the cube goes beside the cylinder, at the rim's height."""
    from supermimic.contracts import Box3D, SceneObject

    def seg(name, centre, extent, top, opening=None):
        return SceneObject(id=name, mask={"size": [4, 4], "counts": [16]}, box=[0, 0, 1, 1], centroid=list(centre),
                           extent=list(extent), appearance=_appearance(), is_receptacle=opening is not None,
                           top_z=top, opening=opening)

    tray = seg("white_plate", [0.384, 0.298, -0.101], [0.166, 0.166, 0.021], -0.091,
               Box3D(min=[0.3174, 0.2317, -0.112], max=[0.4500, 0.3645, 0.009]))
    cylinder = seg("green_cylinder", [0.381, 0.318, -0.079], [0.046, 0.048, 0.067], -0.045)
    cube = seg("blue_cube", [0.532, 0.224, -0.085], [0.048, 0.048, 0.054], -0.058)
    hand = [(np.array([0.0219, 0.0613]), 0.0220), (np.array([0.0219, 0.0963]), -0.0280),
            (np.array([0.0509, 0.0613]), -0.0360)]  # the open fingers, the knuckles, the palm (``hand_parts``)
    r = release_point(tray, cube, 0.04, aim=np.array([0.283, 0.344, -0.193]), occupants=[cylinder], hand=hand)
    gap = np.abs(r[:2] - np.asarray(cylinder.centroid[:2])) - (np.asarray(cylinder.extent[:2]) + cube.extent[:2]) / 2
    assert np.max(gap) >= -1e-9  # the cube's footprint clears the cylinder's
    assert r[2] == -0.091 + cube.extent[2] / 2 + 0.04  # at the rim's height, not over the cylinder's top
    lo, hi = np.asarray(tray.opening.min[:2]), np.asarray(tray.opening.max[:2])
    half = np.asarray(cube.extent[:2]) / 2
    assert np.all(r[:2] - half >= lo - 1e-9) and np.all(r[:2] + half <= hi + 1e-9)  # all of it over the opening
