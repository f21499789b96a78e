"""One appearance descriptor for every service: perception's objects and the planner's demo regions compare alike."""

from __future__ import annotations

import numpy as np


def test_perception_describes_objects_with_the_shared_descriptor():
    from sm_perception.algorithms.appearance import describe_appearance
    from supermimic.appearance import describe_region, similarity

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    rgb[10:30, 20:44] = (200, 40, 30)
    mask = np.zeros((48, 64), bool)
    mask[10:30, 20:44] = True
    a = describe_appearance(rgb, mask, extent_m=[0.05, 0.04, 0.03])
    b = describe_region(rgb, mask, extent_m=[0.05, 0.04, 0.03])
    assert a == b
    assert a.aspect == 24 / 20 and a.area_px == 480 and a.extent_m == [0.05, 0.04, 0.03]
    assert similarity(a, b) == 1.0
    other = describe_region(rgb, ~mask)
    assert similarity(a, other) < 0.7


def _scene(obj_rgb, other_rgb, table_rgb=(150, 140, 125), size=(120, 160)):
    """A table with two objects side by side, their masks."""
    img = np.empty((*size, 3), np.float32)
    img[:] = table_rgb
    rng = np.random.default_rng(1)
    img += rng.normal(0, 4, img.shape)  # sensor noise
    a, b = np.zeros(size, bool), np.zeros(size, bool)
    a[30:80, 20:70] = True
    b[30:80, 90:140] = True
    img[a], img[b] = obj_rgb, other_rgb
    img[a] += rng.normal(0, 6, (a.sum(), 3))
    img[b] += rng.normal(0, 6, (b.sum(), 3))
    return img, a, b


def _light(img, cast=(1.0, 1.0, 1.0), shadow=None, shade=0.45):
    """The same scene under another light: a colour cast over everything, and a shadow (the hand's) over ``shadow``."""
    out = img * np.asarray(cast, np.float32)
    if shadow is not None:
        out[shadow] *= shade
    return np.clip(out, 0, 255).astype(np.uint8)


def test_an_object_under_a_colour_cast_and_a_shadow_still_matches_itself_better_than_another():
    """Demo under a warm lamp with the hand's shadow across the object; robot scene under cool daylight. Each object
    must match itself better than the look-alike next to it (beige vs light grey, orange vs red, ...)."""
    from supermimic.appearance import describe_region, similarity

    pairs = [((200, 180, 140), (175, 175, 175)),  # beige block vs light grey block
             ((220, 120, 40), (200, 50, 45)),  # orange vs red
             ((70, 120, 200), (80, 170, 160))]  # blue vs teal
    for obj_rgb, other_rgb in pairs:
        img, a, b = _scene(obj_rgb, other_rgb)
        shadow = np.zeros(a.shape, bool)
        shadow[30:60, 20:55] = True  # the hand's shadow over most of the object, not its neighbour
        demo = _light(img, cast=(1.18, 1.0, 0.78), shadow=shadow)  # warm lamp
        robot = _light(img, cast=(0.88, 0.97, 1.15))  # cool daylight
        ref = describe_region(demo, a)
        same, other = similarity(ref, describe_region(robot, a)), similarity(ref, describe_region(robot, b))
        assert same > other + 0.02, (obj_rgb, other_rgb, round(same, 3), round(other, 3))


def test_the_colour_cast_is_divided_out_under_neutral_and_tinted_light():
    from supermimic.appearance import describe_region, similarity

    img, a, _ = _scene((200, 60, 50), (60, 60, 200))
    neutral, tinted = _light(img), _light(img, cast=(1.25, 1.0, 0.7))
    assert similarity(describe_region(neutral, a), describe_region(tinted, a)) > 0.9


def test_white_and_grey_are_told_apart_under_a_cast_by_brightness():
    """Achromatic objects differ only in brightness, which the colour term keeps for them. (A shadow over much of a
    white object makes it look grey by its mean colour: the descriptor cannot tell that case apart.)"""
    from supermimic.appearance import describe_region, similarity

    img, a, b = _scene((240, 240, 235), (150, 150, 150))
    demo, robot = _light(img, cast=(1.18, 1.0, 0.78)), _light(img, cast=(0.88, 0.97, 1.15))
    ref = describe_region(demo, a)
    assert similarity(ref, describe_region(robot, a)) > similarity(ref, describe_region(robot, b)) + 0.1
