"""Helpers of the videogen tests: a synthetic tabletop image, colour segmentation, polling and a ready client."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
from fastapi.testclient import TestClient

H, W = 240, 320
OBJECT = (slice(150, 180), slice(50, 80))  # rows, cols of the red block
DESTINATION = [220.0, 120.0, 300.0, 200.0]  # (u0, v0, u1, v1)


def scene() -> tuple[np.ndarray, np.ndarray]:
    """A shaded table (no pure black anywhere) with a red block, and the block's mask."""
    vv, uu = np.mgrid[0:H, 0:W]
    image = np.stack([70 + 0.15 * uu, 90 + 0.2 * vv, 110 + 0.1 * (uu + vv) % 40], axis=-1).astype(np.uint8)
    image[120:200, 220:300] = [150, 150, 160]  # a grey tray: the destination
    image[OBJECT] = [220, 30, 30]
    mask = np.zeros((H, W), bool)
    mask[OBJECT] = True
    return image, mask


def red_mask(frame: np.ndarray) -> np.ndarray:
    f = frame.astype(int)
    return (f[..., 0] > 150) & (f[..., 1] < 90) & (f[..., 2] < 90)


def wait_until(client: TestClient, gid: str, done=("succeeded", "failed", "cancelled"), timeout: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        body = client.get(f"/v1/generations/{gid}").json()
        if body["status"] in done:
            return body
        time.sleep(0.02)
    raise AssertionError(f"generation {gid} still {body['status']} after {timeout} s")


def ready_client(app) -> Iterator[TestClient]:
    with TestClient(app) as client:
        deadline = time.monotonic() + 120
        while client.get("/readyz").status_code != 200:
            if time.monotonic() > deadline:
                raise AssertionError(f"not ready: {client.get('/readyz').json()}")
            time.sleep(0.02)
        yield client
