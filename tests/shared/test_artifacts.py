from __future__ import annotations

import pytest
from supermimic.artifacts import ArtifactNameError, ArtifactStore, check_name, read_uri


@pytest.mark.parametrize("name", ["../etc/passwd", "a/b", "..", ".hidden", "", "x" * 300, "a\\b"])
def test_bad_names_are_refused(name: str) -> None:
    with pytest.raises(ArtifactNameError):
        check_name(name)


def test_local_store_round_trip(tmp_path, monkeypatch) -> None:
    store = ArtifactStore(str(tmp_path / "store"))
    uri = store.put("job-1", "track.json", b"{}")
    with pytest.raises(ValueError, match="outside the folders"):  # by-reference blobs are off unless a root is named
        read_uri(uri)
    monkeypatch.setenv("SM_BLOB_ROOTS", str(tmp_path / "store"))
    assert uri.startswith("file://") and read_uri(uri) == b"{}"
    (tmp_path / "secret.txt").write_text("no")
    for outside in ((tmp_path / "secret.txt").as_uri(), uri.replace("job-1/track.json", "../secret.txt"),
                    "file:///etc/passwd", "http://169.254.169.254/latest"):
        with pytest.raises(ValueError):
            read_uri(outside)
    assert store.get("job-1", "track.json") == b"{}" and store.exists("job-1", "track.json")
    assert store.list("job-1") == ["track.json"]
    store.delete_namespace("job-1")
    assert store.list("job-1") == []
    with pytest.raises(ArtifactNameError):
        store.get("job-1", "../../secret")


def test_s3_store_round_trip_under_a_prefix(monkeypatch) -> None:
    """The S3-compatible store against moto's in-process S3: keys live under the root URI's prefix, and deleting a
    job's namespace removes its objects only (another job's, and anything outside the prefix, stay)."""
    boto3 = pytest.importorskip("boto3")
    moto = pytest.importorskip("moto")
    for k, v in {"AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test", "AWS_DEFAULT_REGION": "us-east-1"}.items():
        monkeypatch.setenv(k, v)
    with moto.mock_aws():
        s3 = boto3.client("s3")
        s3.create_bucket(Bucket="artifacts")
        s3.put_object(Bucket="artifacts", Key="job-1/outside.txt", Body=b"not the store's")
        store = ArtifactStore("s3://artifacts/supermimic/prod")
        uri = store.put("job-1", "track.json", b"{}")
        assert uri == "s3://artifacts/supermimic/prod/job-1/track.json"
        store.put("job-1", "demo.mp4", b"\x00" * 10)
        store.put("job-2", "track.json", b"[]")
        assert store.get("job-1", "track.json") == b"{}"
        assert store.exists("job-1", "demo.mp4") and not store.exists("job-1", "nope.json")
        assert store.list("job-1") == ["demo.mp4", "track.json"]
        store.delete_namespace("job-1")
        assert store.list("job-1") == [] and store.list("job-2") == ["track.json"]
        assert s3.get_object(Bucket="artifacts", Key="job-1/outside.txt")["Body"].read() == b"not the store's"
        with pytest.raises(ArtifactNameError):
            store.put("job-1", "../escape", b"")


def test_a_store_opened_to_read_back_reads_its_own_uris_and_no_other(tmp_path, monkeypatch) -> None:
    monkeypatch.delenv("SM_BLOB_ROOTS", raising=False)
    mine = ArtifactStore(str(tmp_path / "mine"), read_back=True)
    theirs = ArtifactStore(str(tmp_path / "theirs"))
    uri = mine.put("job-1", "obs.png", b"png")
    assert mine.shared_by_uri and mine.uri("job-1", "obs.png") == uri and read_uri(uri) == b"png"
    with pytest.raises(ValueError, match="outside the folders"):
        read_uri(theirs.put("job-1", "obs.png", b"png"))
    with pytest.raises(ValueError):
        read_uri(uri.replace("job-1/obs.png", "../theirs/job-1/obs.png"))
