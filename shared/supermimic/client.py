"""The one HTTP client helper for calls between Super-Mimic processes.

Every call has a deadline and bounded retries with exponential backoff (connect errors, timeouts, 5xx and 429).
Retried POSTs carry an ``Idempotency-Key`` so expensive work is not done twice. Failures become typed exceptions
that name the service and the call.
"""

from __future__ import annotations

import asyncio
import json
import random
import time
import uuid
from collections.abc import Iterable, Iterator
from typing import Any, TypeVar

import httpx
from pydantic import BaseModel

from supermimic.contracts.errors import DECLARED, Category, meaning
from supermimic.service import REQUEST_ID_HEADER, SERVICE_TOKEN_HEADER, TIMEOUT_HEADER, request_id_var

M = TypeVar("M", bound=BaseModel)
IDEMPOTENCY_HEADER = "Idempotency-Key"


class ServiceCallError(Exception):
    """A call to another service failed. ``retryable`` says whether trying later may succeed."""

    def __init__(
        self,
        service: str,
        call: str,
        message: str,
        status: int | None = None,
        code: str | None = None,
        retryable: bool = False,
        details: dict[str, Any] | None = None,
    ):
        super().__init__(f"{service} {call}: {message}")
        self.service, self.call, self.message = service, call, message
        self.status, self.code, self.retryable, self.details = status, code, retryable, details or {}


class ServiceUnavailable(ServiceCallError):
    """Down, timing out, or answering 5xx/429 past the retry budget."""


class ServiceTimedOut(ServiceUnavailable):
    """The service did not answer within the call's deadline: it may be up but slower than the work allows."""


class ServiceRejected(ServiceCallError):
    """The service answered 4xx (the request itself is wrong), or a 5xx with a declared error code that is not
    transient (its own verdict, ``contracts.errors``): either way it is not retried."""


class ServiceClient:
    """Async client for one service, e.g. ``ServiceClient("perception", "http://127.0.0.1:8003")``."""

    def __init__(
        self,
        service: str,
        base_url: str,
        timeout_s: float = 30.0,
        retries: int = 3,
        backoff_s: float = 0.2,
        max_backoff_s: float = 5.0,
        token: str | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
    ):
        self.service, self.base_url = service, base_url.rstrip("/")
        self.timeout_s, self.retries = timeout_s, retries
        self.backoff_s, self.max_backoff_s = backoff_s, max_backoff_s
        self.token = token
        limits = httpx.Limits(max_connections=64, max_keepalive_connections=32)
        self._http = httpx.AsyncClient(base_url=self.base_url, limits=limits, transport=transport)

    async def aclose(self) -> None:
        await self._http.aclose()

    async def request(
        self,
        method: str,
        path: str,
        *,
        json: Any = None,
        params: dict[str, Any] | None = None,
        timeout_s: float | None = None,
        deadline: float | None = None,
        idempotency_key: str | None = None,
        retries: int | None = None,
        headers: dict[str, str] | None = None,
        retry_timeouts: bool = True,
    ) -> httpx.Response:
        """Send with retries. ``deadline`` is an absolute ``time.monotonic()`` bound over all attempts.

        Every attempt tells the service how long its caller waits (``X-Timeout-S``, seconds from receipt), so the
        service stops work nobody will read. ``retry_timeouts=False``: a timed-out attempt is not sent again (the
        caller gave the work all the time it may take; the same work would time out again)."""
        call = f"{method} {path}"
        headers = {**(headers or {}),
                   REQUEST_ID_HEADER: request_id_var.get() if request_id_var.get() != "-" else uuid.uuid4().hex[:16]}
        if self.token:
            headers[SERVICE_TOKEN_HEADER] = self.token
        if method.upper() == "POST":
            headers[IDEMPOTENCY_HEADER] = idempotency_key or uuid.uuid4().hex
        attempts = 1 + (self.retries if retries is None else retries)
        last: ServiceCallError | None = None
        for attempt in range(attempts):
            per_call = timeout_s or self.timeout_s
            if deadline is not None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                per_call = min(per_call, remaining)
            headers[TIMEOUT_HEADER] = f"{per_call:.3f}"
            try:
                resp = await self._http.request(method, path, json=json, params=params, headers=headers, timeout=per_call)
            except httpx.TimeoutException as exc:
                last = ServiceTimedOut(self.service, call, f"timed out after {per_call:.1f} s ({type(exc).__name__})",
                                       retryable=True)
                if not retry_timeouts:
                    break
            except httpx.TransportError as exc:
                last = ServiceUnavailable(self.service, call, f"unreachable ({type(exc).__name__}: {exc})", retryable=True)
            else:
                if resp.status_code < 400:
                    return resp
                code, message, details = _error_fields(resp)
                if (resp.status_code >= 500 and code in DECLARED
                        and meaning(code).category is not Category.TRANSIENT):
                    # the service's own verdict under a 5xx (the planner's vlm_invalid_output once its repairs ran
                    # out), not an outage: the same request would get the same answer
                    raise ServiceRejected(self.service, call, message, resp.status_code, code, details=details)
                if resp.status_code == 429 or resp.status_code >= 500:
                    last = ServiceUnavailable(
                        self.service, call, message, resp.status_code, code, retryable=True, details=details
                    )
                    retry_after = resp.headers.get("Retry-After")
                    if retry_after and retry_after.replace(".", "", 1).isdigit():
                        await self._sleep(min(float(retry_after), self.max_backoff_s), deadline)
                        continue
                else:
                    raise ServiceRejected(self.service, call, message, resp.status_code, code, details=details)
            if attempt + 1 < attempts:
                delay = min(self.max_backoff_s, self.backoff_s * 2**attempt) * (0.5 + random.random() / 2)
                await self._sleep(delay, deadline)
        if last is None:
            last = ServiceTimedOut(self.service, call, "deadline exceeded before the call could be made", retryable=True)
        raise last

    async def call(self, method: str, path: str, body: BaseModel | None, response_model: type[M], **kw: Any) -> M:
        """Send a contract model, parse the answer into ``response_model``."""
        payload = body.model_dump(mode="json") if body is not None else None
        resp = await self.request(method, path, json=payload, **kw)
        try:
            return response_model.model_validate_json(resp.content)
        except ValueError as exc:
            raise ServiceRejected(self.service, f"{method} {path}", f"answer does not match the contract: {exc}") from exc

    @staticmethod
    async def _sleep(delay: float, deadline: float | None) -> None:
        if deadline is not None:
            delay = max(0.0, min(delay, deadline - time.monotonic()))
        await asyncio.sleep(delay)


def _error_fields(resp: httpx.Response) -> tuple[str | None, str, dict[str, Any]]:
    try:
        body = resp.json()
    except ValueError:
        return None, f"HTTP {resp.status_code}: {resp.text[:300]}", {}
    if isinstance(body, dict) and "message" in body:
        return body.get("code"), str(body["message"]), body.get("details") or {}
    if isinstance(body, dict) and "detail" in body:
        return None, str(body["detail"]), {}
    return None, f"HTTP {resp.status_code}", {}


def parse_sse(lines: Iterable[str]) -> Iterator[dict[str, Any]]:
    """Server-Sent Events -> ``{id, event, data}`` dicts (``data`` parsed as JSON), one per blank-line-ended event."""
    current: dict[str, Any] = {}
    for line in lines:
        if not line:
            if "data" in current:
                yield current
            current = {}
        elif line.startswith("id: "):
            current["id"] = line[4:]
        elif line.startswith("event: "):
            current["event"] = line[7:]
        elif line.startswith("data: "):
            current["data"] = json.loads(line[6:])
