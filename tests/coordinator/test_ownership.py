"""Job ownership: a job belongs to the API key id that created it. Its owner's keys (and admin keys) see, follow,
download and cancel it; to anyone else it is a 404 exactly like a job that does not exist."""

from __future__ import annotations

import pytest
from conftest import ADMIN_KEY, OTHER_KEY, ROTATED_KEY


def _as(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


def test_someone_elses_job_is_not_found_on_every_route(make_coordinator, demo_mp4):
    coordinator = make_coordinator(workers="0")  # the job stays queued, so cancel is still possible
    job = coordinator.submit(demo_mp4).json()
    assert job["owner"] == "tester"
    jid = job["id"]
    missing = "0" * 32
    routes = [("GET", f"/v1/jobs/{jid}"), ("GET", f"/v1/jobs/{jid}/events"), ("GET", f"/v1/jobs/{jid}/artifacts"),
              ("GET", f"/v1/jobs/{jid}/artifacts/demo.mp4"), ("POST", f"/v1/jobs/{jid}:cancel")]
    http = coordinator.http
    for method, path in routes:
        theirs = http.request(method, path, headers=_as(OTHER_KEY))
        nothing = http.request(method, path.replace(jid, missing), headers=_as(OTHER_KEY))
        assert theirs.status_code == nothing.status_code == 404, (method, path, theirs.text)
        assert theirs.json()["code"] == nothing.json()["code"] == "job_not_found"
        assert theirs.json()["message"].replace(jid, missing) == nothing.json()["message"]  # nothing tells them apart
    assert http.get("/v1/jobs", headers=_as(OTHER_KEY)).json()["items"] == []
    assert http.get(f"/v1/jobs/{jid}").json()["status"] == "queued"  # the intruder's cancel did nothing

    # the owner's other key, and an admin key, see it
    assert http.get(f"/v1/jobs/{jid}", headers=_as(ROTATED_KEY)).status_code == 200
    assert [j["id"] for j in http.get("/v1/jobs", headers=_as(ROTATED_KEY)).json()["items"]] == [jid]
    assert http.get(f"/v1/jobs/{jid}/artifacts/demo.mp4", headers=_as(ADMIN_KEY)).content == demo_mp4
    assert http.get(f"/v1/jobs/{jid}/artifacts", headers=_as(ADMIN_KEY)).status_code == 200
    assert http.post(f"/v1/jobs/{jid}:cancel", headers=_as(ADMIN_KEY)).json()["status"] == "cancelled"
    with http.stream("GET", f"/v1/jobs/{jid}/events", headers=_as(ADMIN_KEY)) as resp:
        assert resp.status_code == 200


def test_listing_is_scoped_to_the_owner_and_admin_sees_all(make_coordinator, demo_mp4):
    coordinator = make_coordinator(workers="0")
    mine = [coordinator.submit(demo_mp4).json()["id"] for _ in range(3)]
    theirs = [coordinator.submit(demo_mp4, headers=_as(OTHER_KEY)).json()["id"] for _ in range(2)]
    http = coordinator.http
    page = http.get("/v1/jobs", params={"limit": 2}).json()
    rest = http.get("/v1/jobs", params={"limit": 2, "cursor": page["next_cursor"]}).json()
    assert [j["id"] for j in page["items"] + rest["items"]] == mine[::-1] and rest["next_cursor"] is None
    assert [j["id"] for j in http.get("/v1/jobs", headers=_as(OTHER_KEY)).json()["items"]] == theirs[::-1]
    everyone = http.get("/v1/jobs", headers=_as(ADMIN_KEY), params={"status": "queued"}).json()["items"]
    assert sorted(j["id"] for j in everyone) == sorted(mine + theirs)
    assert {j["owner"] for j in everyone} == {"tester", "other"}


def test_idempotency_keys_are_per_owner(make_coordinator, demo_mp4):
    coordinator = make_coordinator(workers="0")
    key = {"Idempotency-Key": "lab-run-1"}
    first = coordinator.submit(demo_mp4, headers=key).json()
    again = coordinator.submit(demo_mp4, headers=key).json()
    assert again["id"] == first["id"]
    # the same key from another owner, with another body: a new job of theirs, not a conflict naming ours
    theirs = coordinator.submit(demo_mp4, setting="video_constraints", instruction="only the lemon",
                                headers={**key, **_as(OTHER_KEY)})
    assert theirs.status_code == 202 and theirs.json()["id"] != first["id"] and theirs.json()["owner"] == "other"


@pytest.mark.parametrize("keys", ["alice=", "=secret", "al ice=secret", "alice=secret:root", "a=b,c=d:superuser"])
def test_malformed_api_keys_refuse_to_start(keys):
    from sm_coordinator.settings import Settings

    with pytest.raises(ValueError):
        Settings(api_keys=keys, redis_url="redis://127.0.0.1:1/0").keys()


def test_api_keys_parse_ids_roles_and_bare_keys():
    from sm_coordinator.settings import Settings

    keys = Settings(api_keys="alice=k1, alice=k2 ,ops=k3:admin,barekey").keys()
    assert [(k.owner, k.secret, k.admin) for k in keys[:3]] == [("alice", "k1", False), ("alice", "k2", False),
                                                                ("ops", "k3", True)]
    assert keys[3].owner.startswith("key-") and keys[3].secret == "barekey" and not keys[3].admin
    assert "k1" not in repr(keys[0])  # secrets stay out of logs
