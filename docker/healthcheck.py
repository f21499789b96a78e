"""Container health probe for HEALTHCHECK and compose: exit 0 when the URL answers 2xx, else 1. Stdlib only.

Usage: ``python /opt/supermimic/docker/healthcheck.py http://127.0.0.1:8001/readyz``. /readyz is 503 until the
backend is loaded and warm, so a container is healthy only when it can serve.
"""

from __future__ import annotations

import sys
import urllib.error
import urllib.request


def probe(url: str, timeout_s: float = 5.0) -> int:
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as response:
            return 0 if 200 <= response.status < 300 else 1
    except (urllib.error.URLError, OSError) as exc:
        print(f"unhealthy: {url}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print("usage: healthcheck.py URL", file=sys.stderr)
        sys.exit(2)
    sys.exit(probe(sys.argv[1]))
