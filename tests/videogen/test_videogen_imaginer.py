"""The kinematic imaginer's algorithms, on a synthetic tabletop image."""

from __future__ import annotations

import numpy as np
import pytest
from sm_videogen.imaginer import (
    box_centre,
    imagine_pick_and_place,
    inpaint_hole,
    mask_centroid,
    mask_from_box,
    plan_image_path,
)
from sm_videogen.scoring import appearance_consistency

from .vg_helpers import DESTINATION, OBJECT, H, W, red_mask, scene


@pytest.fixture(scope="module")
def imagined():
    image, mask = scene()
    frames, path = imagine_pick_and_place(image, mask, DESTINATION, 81)
    return image, mask, frames, path


def test_size_length_and_frame_zero(imagined):
    image, _, frames, path = imagined
    assert frames.shape == (81, H, W, 3) and frames.dtype == np.uint8
    assert len(path) == 81
    assert np.array_equal(frames[0], image)


@pytest.mark.parametrize("n", [2, 17])
def test_requested_length(n):
    image, mask = scene()
    frames, _ = imagine_pick_and_place(image, mask, DESTINATION, n)
    assert frames.shape == (n, H, W, 3)


def test_centroid_follows_the_planned_path(imagined):
    _, _, frames, path = imagined
    errors = [np.linalg.norm(mask_centroid(red_mask(f)) - uv) for f, uv in zip(frames, path.uv)]
    assert max(errors) <= 2.0, f"worst centroid error {max(errors):.2f} px"


def test_path_lifts_then_places(imagined):
    _, mask, _, path = imagined
    start = mask_centroid(mask)
    assert np.allclose(path.uv[0], start)
    assert np.allclose(path.uv[-1], box_centre(DESTINATION))
    assert path.uv[:, 1].min() < min(start[1], path.uv[-1, 1]) - 10, "no lift: the arc must rise above both ends"
    assert path.lift.max() == pytest.approx(1.0, abs=0.02) and path.lift[0] == 0 and path.lift[-1] == 0


def test_lands_inside_destination_box(imagined):
    _, _, frames, _ = imagined
    last = red_mask(frames[-1])
    u, v = mask_centroid(last)
    u0, v0, u1, v1 = DESTINATION
    assert u0 <= u <= u1 and v0 <= v <= v1
    vs, us = np.nonzero(last)
    assert us.min() >= u0 and us.max() < u1 and vs.min() >= v0 and vs.max() < v1, "object must rest inside the box"


def test_hole_is_filled(imagined):
    image, mask, frames, _ = imagined
    last = frames[-1].astype(int)
    hole = last[OBJECT]
    assert not red_mask(frames[-1])[OBJECT].any(), "the object is still at its start"
    assert hole.sum(axis=-1).min() > 60, "a black region is left where the object was"
    rows, cols = OBJECT
    ring = image[rows.start - 6 : rows.stop + 6, cols.start - 6 : cols.stop + 6].astype(int)
    ring_mean = ring[~np.pad(np.ones_like(mask[OBJECT]), 6).astype(bool)].mean(axis=0)
    assert np.abs(hole.mean(axis=(0, 1)) - ring_mean).max() < 25, "the fill does not match its surroundings"


def test_inpaint_keeps_pixels_outside_the_hole():
    image, mask = scene()
    filled = inpaint_hole(image, mask)
    grown = np.zeros_like(mask)
    grown[145:185, 45:85] = True
    assert np.array_equal(filled[~grown], image[~grown])
    assert not red_mask(filled).any()


def test_perspective_scale_from_depths():
    image, mask = scene()
    frames, path = imagine_pick_and_place(image, mask, DESTINATION, 21, object_depth=1.0, destination_depth=1.25)
    assert path.scale[-1] == pytest.approx(0.8)
    ratio = red_mask(frames[-1]).sum() / mask.sum()
    assert ratio == pytest.approx(0.64, rel=0.12)


def test_path_planned_in_the_base_frame_with_camera():
    # Camera 1 m above the table looking straight down: camera z = -base z, table at base z = 0.
    K = np.array([[300.0, 0, W / 2], [0, 300.0, H / 2], [0, 0, 1]])
    T_base_cam = np.array([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 1.0], [0, 0, 0, 1]])
    path = plan_image_path(
        np.array([65.0, 165.0]), np.array([260.0, 160.0]), 41, 30, (H, W),
        object_depth=1.0, destination_depth=1.0, K=K, T_base_cam=T_base_cam,
    )
    assert np.allclose(path.uv[0], [65, 165]) and np.allclose(path.uv[-1], [260, 160])
    top = int(np.argmax(path.lift))
    assert path.scale[top] == pytest.approx(1.0 / (1.0 - 0.12), rel=0.02), "lifted 12 cm toward the camera"
    assert np.allclose(path.scale[[0, -1]], 1.0)


def test_mask_from_box_finds_the_object():
    image, mask = scene()
    found = mask_from_box(image, [46, 146, 84, 184])
    iou = (found & mask).sum() / (found | mask).sum()
    assert iou > 0.8


def test_appearance_score_prefers_a_kept_object():
    image, mask = scene()
    kept, _ = imagine_pick_and_place(image, mask, DESTINATION, 17)
    melted = kept.copy()
    for i, f in enumerate(melted[1:], start=1):  # the object dissolves: it shrinks and turns grey
        m = red_mask(f)
        vs, us = np.nonzero(m)
        keep = (np.abs(us - us.mean()) < 15 * (1 - i / 17)) & (np.abs(vs - vs.mean()) < 15 * (1 - i / 17))
        f[vs[~keep], us[~keep]] = [128, 128, 128]
    good, bad = appearance_consistency(kept, mask), appearance_consistency(melted, mask)
    assert good > 0.8 and bad < good - 0.2
