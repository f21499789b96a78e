"""The loop's state is one model, checkpointed after every iteration; its keys and seeds come from one helper."""

from __future__ import annotations

import json

import redis
from sm_coordinator.pipeline import LOOP_KEY, AttemptId, LoopState, first_scene, object_queries, plan_key
from supermimic import codec
from supermimic.contracts import BaselinePlan, MaskRLE, ObjectDescriptor, PlanStep


def test_attempt_ids_make_every_key_seed_and_command_id():
    aid = AttemptId(step=2, attempt=3)
    assert aid.key == "s2a3" and aid.seed(100) == 103 and aid.command_id("job") == "job:2:3"
    assert aid.after.observation == "s2a3-after" and aid.after.objects == "s2a3-after-obj"
    assert first_scene(0).observation == "it0-obs" and first_scene(0).objects == "it0-obj" and plan_key(4) == "it4"
    assert AttemptId(2, 4).seed(100) != aid.seed(100)  # a retry imagines another future


def test_the_loop_state_is_checkpointed_as_one_object(coordinator, demo_mp4, world, redis_url):
    world.verify_failures = 1  # step 0 takes two attempts
    done = coordinator.wait(coordinator.submit(demo_mp4).json()["id"])
    assert done["status"] == "succeeded", done["error"]
    r = redis.Redis.from_url(redis_url, decode_responses=True)
    stored = r.hget(f"{coordinator.env['COORDINATOR_KEY_PREFIX']}:ckpt:{done['id']}", LOOP_KEY)
    state = LoopState.model_validate_json(json.loads(stored)["inline"])
    assert state.verified == [0, 1] and state.abandoned == [] and state.attempts == {0: 2, 1: 1}
    assert state.iteration == 3 and state.replans == 1 and state.M == 2
    assert state.scene is not None and state.scene.observation == "s1a1-after"  # where the next plan would start


def test_the_scene_is_segmented_for_what_the_baseline_names(coordinator, demo_mp4, world):
    """A text-prompted segmentation (Grounded SAM 2) needs queries: every /v1/objects call of a video job carries the
    baseline's object and destination texts, once each, in plan order."""
    done = coordinator.wait(coordinator.submit(demo_mp4).json()["id"])
    assert done["status"] == "succeeded", done["error"]
    assert world.object_queries and all(q == ["thing 0", "bowl", "thing 1"] for q in world.object_queries)


def test_grasps_are_asked_with_the_scene_s_receptacles(coordinator, demo_mp4, world):
    """Perception's grasp sampler must not take a tray's walls for what the target stands on: every /v1/grasps call
    carries the masks of the segmentation's receptacles (the doubles' bowl), never the target's own."""
    from doubles import LOC_BOX, OBJ_BOX, _box_mask

    done = coordinator.wait(coordinator.submit(demo_mp4).json()["id"])
    assert done["status"] == "succeeded", done["error"]
    assert world.grasp_receptacles
    for masks in world.grasp_receptacles:
        decoded = [codec.rle_to_mask(MaskRLE.model_validate(m)) for m in masks]
        assert len(decoded) == 1 and (decoded[0] == _box_mask(LOC_BOX)).all()
        assert not (decoded[0] & _box_mask(OBJ_BOX)).any()


def test_object_queries_skip_blank_texts_and_need_a_baseline():
    def step(obj: str, dest: str) -> PlanStep:
        return PlanStep(object=ObjectDescriptor(text=obj), destination=ObjectDescriptor(text=dest))

    assert object_queries(BaselinePlan(source="t", steps=[step(" red cube ", "bowl"), step("  ", "bowl")])) == [
        "red cube", "bowl"]
    assert object_queries(BaselinePlan(source="t", steps=[])) is None and object_queries(None) is None
