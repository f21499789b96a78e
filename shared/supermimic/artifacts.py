"""Artifact store: large payloads by URI. A local folder by default (``file://``), S3-compatible when configured."""

from __future__ import annotations

import os
import re
from pathlib import Path
from urllib.parse import urlparse

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,199}$")


class ArtifactNameError(ValueError):
    """An artifact name that could escape its folder (``..``, ``/``, ...)."""


def check_name(name: str) -> str:
    if not _NAME.match(name) or ".." in name:
        raise ArtifactNameError(f"invalid artifact name {name!r}: use letters, digits, '.', '_' and '-' only")
    return name


class ArtifactStore:
    """Stores bytes under ``<namespace>/<name>``. ``root`` is a folder path or an ``s3://bucket/prefix`` URI.

    ``read_back``: this process may read the folder store's ``file://`` URIs with ``read_uri`` (the coordinator decodes
    the observations it passes to the services by reference); otherwise only the folders ``SM_BLOB_ROOTS`` names."""

    def __init__(self, root: str, s3_endpoint: str | None = None, read_back: bool = False):
        self.root = root
        self._s3 = None
        if root.startswith("s3://"):
            try:
                import boto3  # optional: only needed for an S3-compatible store
            except ImportError as exc:
                raise RuntimeError("an s3:// artifact root needs boto3 (pip install 'supermimic-shared[s3]')") from exc
            self._s3 = boto3.client("s3", endpoint_url=s3_endpoint)
            parsed = urlparse(root)
            self._bucket, self._prefix = parsed.netloc, parsed.path.strip("/")
        else:
            Path(root).mkdir(parents=True, exist_ok=True)
            if read_back:  # the folder comes from this process's settings, never from a caller
                _OWN_ROOTS.add(Path(root).resolve())

    @property
    def shared_by_uri(self) -> bool:
        """Can another process read this store's URIs with ``read_uri``? A folder store can, where the folder is
        mounted at the same path and listed in ``SM_BLOB_ROOTS`` (the shared artifact volume); an S3 store's URIs
        need S3 credentials the services do not hold."""
        return self._s3 is None

    def _key(self, namespace: str, name: str) -> str:
        check_name(namespace)
        check_name(name)
        return f"{namespace}/{name}"

    def _object_key(self, key: str) -> str:
        """The S3 object key of a store key: under the root URI's prefix."""
        return f"{self._prefix}/{key}" if self._prefix else key

    def put(self, namespace: str, name: str, payload: bytes) -> str:
        key = self._key(namespace, name)
        if self._s3 is not None:
            full = self._object_key(key)
            self._s3.put_object(Bucket=self._bucket, Key=full, Body=payload)
            return f"s3://{self._bucket}/{full}"
        path = Path(self.root) / key
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_bytes(payload)
        os.replace(tmp, path)  # atomic: a reader never sees half a file
        return path.resolve().as_uri()

    def uri(self, namespace: str, name: str) -> str:
        """The URI of a stored artifact, as ``put`` returned it."""
        key = self._key(namespace, name)
        if self._s3 is not None:
            return f"s3://{self._bucket}/{self._object_key(key)}"
        return (Path(self.root) / key).resolve().as_uri()

    def get(self, namespace: str, name: str) -> bytes:
        key = self._key(namespace, name)
        if self._s3 is not None:
            return self._s3.get_object(Bucket=self._bucket, Key=self._object_key(key))["Body"].read()
        return (Path(self.root) / key).read_bytes()

    def local_path(self, namespace: str, name: str) -> Path | None:
        """The file behind an artifact of a folder store (to serve it without reading it), None for S3."""
        key = self._key(namespace, name)
        return None if self._s3 is not None else Path(self.root) / key

    def exists(self, namespace: str, name: str) -> bool:
        key = self._key(namespace, name)
        if self._s3 is not None:
            try:
                self._s3.head_object(Bucket=self._bucket, Key=self._object_key(key))
                return True
            except Exception as exc:  # botocore's ClientError; only "not found" means absent
                code = str(getattr(exc, "response", {}).get("Error", {}).get("Code", ""))
                if code in ("404", "NoSuchKey", "NotFound"):
                    return False
                raise
        return (Path(self.root) / key).is_file()

    def list(self, namespace: str) -> list[str]:
        check_name(namespace)
        if self._s3 is not None:
            prefix = self._object_key(f"{namespace}/")
            names: list[str] = []
            for page in self._s3.get_paginator("list_objects_v2").paginate(Bucket=self._bucket, Prefix=prefix):
                names += [o["Key"][len(prefix):] for o in page.get("Contents", [])]
            return sorted(names)
        folder = Path(self.root) / namespace
        return sorted(p.name for p in folder.iterdir() if p.is_file() and not p.name.endswith(".tmp")) if folder.is_dir() else []

    def delete_namespace(self, namespace: str) -> None:
        check_name(namespace)
        if self._s3 is not None:
            for name in self.list(namespace):
                self._s3.delete_object(Bucket=self._bucket, Key=self._object_key(self._key(namespace, name)))
            return
        folder = Path(self.root) / namespace
        if folder.is_dir():
            for p in folder.iterdir():
                p.unlink(missing_ok=True)
            folder.rmdir()


BLOB_ROOTS_ENV = "SM_BLOB_ROOTS"  # where a service may read blobs sent by reference (os.pathsep-separated folders)
_OWN_ROOTS: set[Path] = set()  # the folders of the stores this process opened with read_back


def read_uri(uri: str) -> bytes:
    """Bytes behind a ``file://`` URI inside one of the folders ``$SM_BLOB_ROOTS`` names (the shared artifact
    volume) or inside a store this process opened with ``read_back``, never elsewhere: a caller cannot make a service read its own files.
    An S3 URI needs the store that wrote it. Raises ``ValueError`` for anything else."""
    parsed = urlparse(uri)
    if parsed.scheme != "file":
        raise ValueError(f"cannot resolve artifact URI {uri!r} here: only file:// URIs are readable without a store")
    from urllib.request import url2pathname

    roots = [Path(r).resolve() for r in os.environ.get(BLOB_ROOTS_ENV, "").split(os.pathsep) if r] + [*_OWN_ROOTS]
    path = Path(url2pathname(parsed.path)).resolve()
    if not any(path.is_relative_to(root) for root in roots):
        raise ValueError(f"{uri!r} is outside the folders blobs may be read from ({BLOB_ROOTS_ENV})")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise ValueError(f"{uri!r} cannot be read: {exc.strerror}") from exc
