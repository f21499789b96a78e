from __future__ import annotations

import pytest
from supermimic.artifacts import ArtifactNameError, ArtifactStore, check_name, read_uri


@pytest.mark.parametrize("name", ["../etc/passwd", "a/b", "..", ".hidden", "", "x" * 300, "a\\b"])
def test_bad_names_are_refused(name: str) -> None:
    with pytest.raises(ArtifactNameError):
        check_name(name)


def test_local_store_round_trip(tmp_path) -> None:
    store = ArtifactStore(str(tmp_path / "store"))
    uri = store.put("job-1", "track.json", b"{}")
    assert uri.startswith("file://") and read_uri(uri) == b"{}"
    assert store.get("job-1", "track.json") == b"{}" and store.exists("job-1", "track.json")
    assert store.list("job-1") == ["track.json"]
    store.delete_namespace("job-1")
    assert store.list("job-1") == []
    with pytest.raises(ArtifactNameError):
        store.get("job-1", "../../secret")
