"""A landing beside the thing the hand takes next (irregular_traversal 7703 and 7705, held out).

The hand sets a cube down in a white plate beside a cylinder standing there, lingers over both, and takes the
cylinder next. The after state of the cube's release waits for the hand to leave, so it sees the plate after the
cylinder was taken: the change at the landing holds the cube and the white the cylinder uncovered. The landing was
twice the cube, its look half the plate's, and the plate under it was described as grey (7705: no object in the
robot's scene looked like "a grey container"). The landing is the change less what shows the surface round it
(``_less_surface``). The before state of the cylinder's grasp, likewise, takes the cube's pixels from before the cube
was set down, so it cannot show the cube there (``_hidden``'s ``last_known``; 7703 lost the cylinder's step).
"""

from __future__ import annotations

import numpy as np
from scenes import FAR, FLOOR, H, W, centre, demo, rect
from sm_planner.abstraction import DEFAULT, _hidden, _less_surface, describe_region, find_events, plan_coverage

WHITE, GREEN, BLUE, BLACK = (235, 235, 235), (40, 160, 40), (30, 50, 200), (25, 25, 25)
G1, R1, G2, R2, G3, R3 = 10, 25, 40, 55, 75, 95


def _scene():
    plate, black = rect(90, 170, 150, 260), rect(180, 235, 20, 110)
    cyl_src, cyl_on_plate, cyl_end = rect(20, 40, 30, 44), rect(115, 135, 187, 201), rect(195, 215, 50, 64)
    cube_src, cube_on_plate = rect(20, 50, 240, 270), rect(110, 140, 201, 231)  # touching the cylinder

    def draw(t: int) -> np.ndarray:
        img = np.full((H, W, 3), FLOOR, np.uint8)
        img[plate], img[black] = WHITE, BLACK
        if t < G1:
            img[cyl_src] = GREEN
        elif R1 <= t < G3:
            img[cyl_on_plate] = GREEN
        elif t >= R3:
            img[cyl_end] = GREEN
        if t < G2:
            img[cube_src] = BLUE
        elif t >= R2:
            img[cube_on_plate] = BLUE
        return img

    stops = [(0, FAR), (5, FAR), (G1, centre(cyl_src)), (R1, centre(cyl_on_plate)), (G2, centre(cube_src)),
             (R2, centre(cube_on_plate)), (G3, centre(cyl_on_plate)), (R3, centre(cyl_end)), (110, FAR)]

    def point(t: int) -> np.ndarray:
        for (t0, p0), (t1, p1) in zip(stops, stops[1:], strict=False):
            if t0 <= t <= t1:
                return p0 + (p1 - p0) * (t - t0) / max(t1 - t0, 1)
        return stops[-1][1]

    lingers = rect(100, 150, 160, 240)  # from the cube's release to the cylinder's grasp, over both
    frames = demo(draw, point, lambda t: lingers if R2 <= t <= G3 else None)
    return frames, cube_on_plate, cyl_on_plate, plate


def test_the_landing_beside_the_next_source_is_the_cube_alone_and_the_next_step_is_found():
    frames, cube, cyl, plate = _scene()
    events = find_events(frames, [G1, R1, G2, R2, G3, R3])
    assert [(e.grasp, e.release) for e in events] == [(G1, R1), (G2, R2), (G3, R3)]
    landing = events[1].dest_mask
    assert (landing & cube).sum() > 0.8 * cube.sum()
    assert (landing & cyl).sum() < 0.1 * cyl.sum()  # not the white the cylinder uncovered
    assert np.abs(np.subtract(events[1].object_desc.mean_rgb, BLUE)).sum() < 60
    assert np.abs(np.subtract(events[1].dest_desc.mean_rgb, WHITE)).sum() < 60  # the plate, not grey
    # what the event explains of the demo's changes is the whole change (plan_coverage): held-out tidy_up 7715
    # was flagged with an unexplained change when coverage took the trimmed landing
    assert events[1].landing_change is not None and (events[1].landing_change & cyl).sum() > 0.8 * cyl.sum()
    assert plan_coverage(frames, [G1, R1, G2, R2, G3, R3], events).complete


def test_a_landing_less_its_surface_keeps_a_thing_coloured_like_it_whole():
    img = np.full((H, W, 3), FLOOR, np.uint8)
    plate = rect(60, 200, 60, 260)
    img[plate] = WHITE
    cube, uncovered = rect(100, 130, 100, 130), rect(100, 130, 130, 160)
    img[cube] = BLUE
    known = np.ones((H, W), bool)
    assert np.array_equal(_less_surface(cube | uncovered, img, known), cube)
    img[cube] = WHITE  # a white cube on the white plate: nothing tells it from the plate; the landing stays whole
    assert np.array_equal(_less_surface(cube | uncovered, img, known), cube | uncovered)


def test_the_last_landing_is_hidden_where_the_before_state_knows_it_only_from_before_it_was_set_down():
    img = np.full((H, W, 3), FLOOR, np.uint8)
    cube = rect(100, 130, 100, 130)
    img[cube] = BLUE
    look = describe_region(img, cube)
    known = np.ones((H, W), bool)
    landed = [(rect(20, 50, 20, 50), describe_region(img, rect(20, 50, 20, 50))), (cube, look)]
    assert _hidden(landed, img, known, DEFAULT) == []
    sampled_before = known & ~cube  # its pixels all sampled before the release that set it down
    assert [m is cube for m, _ in _hidden(landed, img, known, DEFAULT, sampled_before)] == [True]
