"""The loop's check that a later motion left an earlier step done: what the step left is gone from where it was
verified when the depth there fell away (``still_done``, ``supermimic.geometry.change.fallen_away``)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import observation
from fastapi.testclient import TestClient
from sm_planner.app import create_app
from sm_planner.planning import still_done
from sm_planner.settings import Settings
from supermimic.codec import depth_blob, mask_to_rle
from supermimic.contracts import KeptRequest, KeptStep, Observation, Transform
from supermimic.geometry.change import KeptParams, fallen_away

H, W = 60, 80
TABLE, BLOCK = 0.80, 0.75  # depth, m: the table, and the top of a 5 cm block standing on it


def scene(blocks: list[tuple[int, int, int, int]], top: float = BLOCK) -> np.ndarray:
    depth = np.full((H, W), TABLE, np.float32)
    for r0, r1, c0, c1 in blocks:
        depth[r0:r1, c0:c1] = top
    return depth


def obs(depth: np.ndarray, camera: np.ndarray | None = None) -> Observation:
    o = observation(np.zeros((H, W, 3), np.uint8))
    update = {"depth": depth_blob(depth)}
    if camera is not None:
        update["T_base_cam"] = Transform.from_array(camera)
    return o.model_copy(update=update)


def region(r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[r0:r1, c0:c1] = True
    return m


BOX = (20, 40, 20, 40)


def verdict(now: np.ndarray, mask: np.ndarray = region(*BOX), since: np.ndarray = scene([BOX]),
            camera: np.ndarray | None = None):
    req = KeptRequest(now=obs(now, camera), steps=[KeptStep(step=3, since=obs(since), region=mask_to_rle(mask))])
    (v,) = still_done(req).steps
    assert v.step == 3
    return v


def test_a_thing_carried_off_is_gone_and_one_left_alone_is_kept():
    gone = verdict(scene([]))
    assert not gone.kept and gone.fallen_share == 1.0 and "gone" in gone.detail
    kept = verdict(scene([BOX]))
    assert kept.kept and kept.fallen_share == 0.0 and kept.pixels == 16 * 16  # the rim (2 px) is not judged


def test_things_set_on_it_or_in_front_of_it_only_come_nearer():
    stacked = scene([BOX])
    stacked[25:35, 25:35] = 0.70  # a cube set on the block
    assert verdict(stacked).kept
    hidden = scene([BOX, (15, 45, 30, 50)], top=0.72)  # something taller set in front, over half of it
    assert verdict(hidden).kept


def test_a_nudge_uncovers_a_sliver_a_push_uncovers_most():
    nudged = verdict(scene([(20, 40, 24, 44)]))  # 4 px (of 20) to the side
    assert nudged.kept and 0 < nudged.fallen_share <= KeptParams().gone_share
    pushed = verdict(scene([(20, 40, 32, 52)]))
    assert not pushed.kept and pushed.fallen_share > KeptParams().gone_share


def test_where_depth_cannot_tell_the_step_is_kept_and_says_why():
    moved = np.eye(4)
    moved[0, 3] = 0.05
    v = verdict(scene([]), camera=moved)
    assert v.kept and v.pixels == 0 and "camera moved" in v.detail
    no_return = scene([])
    no_return[:, :] = 0.0  # the sensor saw nothing
    v = verdict(no_return)
    assert v.kept and v.pixels == 0 and "not judged" in v.detail


def test_a_small_region_is_judged_whole_rim_and_all():
    tiny = (30, 35, 30, 36)  # 30 px: nothing is left of it after the erosion
    v = verdict(scene([]), mask=region(*tiny), since=scene([tiny]))
    assert not v.kept and v.pixels == 30
    assert fallen_away(scene([tiny]), scene([]), region(*tiny))[1] < KeptParams().min_pixels


def test_the_route_answers_each_step_and_refuses_a_region_of_another_size():
    with TestClient(create_app(Settings())) as client:
        for _ in range(100):
            if client.get("/readyz").status_code == 200:
                break
            time.sleep(0.05)
        since = obs(scene([BOX])).model_dump(mode="json")
        body = {"now": obs(scene([])).model_dump(mode="json"), "steps": [
            {"step": 0, "since": since, "region": mask_to_rle(region(*BOX)).model_dump(mode="json")},
            {"step": 2, "since": since, "region": mask_to_rle(region(0, 10, 0, 10)).model_dump(mode="json")}]}
        r = client.post("/v1/still-done", json=body)
        assert r.status_code == 200, r.text
        assert [(v["step"], v["kept"]) for v in r.json()["steps"]] == [(0, False), (2, True)]
        wrong = mask_to_rle(np.zeros((10, 10), bool)).model_dump(mode="json")
        r = client.post("/v1/still-done", json={**body, "steps": [{"step": 1, "since": since, "region": wrong}]})
        assert r.status_code == 422 and r.json()["code"] == "region_size_mismatch"
        assert client.post("/v1/still-done", json={**body, "steps": []}).status_code == 422


@pytest.mark.parametrize("farther_m", [0.01, 0.04])
def test_the_fall_must_exceed_farther_m(farther_m):
    share, n = fallen_away(scene([BOX]), scene([]), region(*BOX), KeptParams(farther_m=farther_m))
    assert n == 256 and share == (1.0 if TABLE - BLOCK > farther_m else 0.0)
