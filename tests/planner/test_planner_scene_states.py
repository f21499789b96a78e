"""Pixels an earlier landing hides in the after state are not "seen" at the grasp (issue 20): a ball picked from
behind a bin that the previous step had just set a tall box in. After the ball's step the box hides where the ball
lay, so "nothing like the ball left the grasp point, which is seen both before and after" rejected the step, though
both of its keyframes were right (MediaPipe wrists, meal_prep demo seed 6112). Pixels an earlier landing, hidden by
the hand in the before state and seen again after, covers are not seen there (``_reseen``).

Synthetic demos: every frame's hand mask is given, so what each composite sees is known exactly.
"""

from __future__ import annotations

from scenes import FAR, centre, demo, drawer, path, rect
from sm_planner.abstraction import baseline_plan, find_events

G1, R1, G2, R2 = 10, 30, 50, 70  # keyframes: grasp, release, grasp, release


def test_a_thing_picked_where_the_previous_step_then_hides_it_is_still_a_step():
    bin_ = rect(60, 120, 30, 110)
    tray = rect(150, 210, 220, 300)
    src_box, land_box = rect(150, 200, 140, 180), rect(45, 100, 50, 90)  # a tall box, standing in the bin
    src_ball, land_ball = rect(48, 62, 63, 77), rect(172, 186, 253, 267)  # the ball lay behind the bin's wall
    stops = [(0, FAR), (5, FAR), (G1, centre(src_box)), (R1, centre(land_box)), (G2, centre(src_ball)),
             (R2, centre(land_ball)), (80, FAR)]

    # the box is drawn last: standing in front of where the ball lay, it hides that from the camera
    draw = drawer([(bin_, (30, 60, 200)), (tray, (235, 235, 235))],
                  [(src_ball, land_ball, (40, 190, 40), G2, R2), (src_box, land_box, (230, 110, 20), G1, R1)])

    # between the box's release and the ball's grasp the hand stays over the box and the ball behind it
    over = rect(35, 110, 40, 100)
    frames = demo(draw, lambda t: path(t, stops), lambda t: over if R1 <= t <= G2 else None)

    events = find_events(frames, [G1, R1, G2, R2])
    assert [(e.grasp, e.release) for e in events] == [(G1, R1), (G2, R2)]
    ball = events[1]
    assert (ball.dest_mask & land_ball).sum() > 0.8 * land_ball.sum()
    assert not ball.evidence["source_seen"]  # the box hides its source: the hand's grasp point stands for it
    assert len(baseline_plan(events).steps) == 2
