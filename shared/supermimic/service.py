"""Service plumbing every Super-Mimic process shares.

``create_service_app`` builds a FastAPI app with:
- ``/healthz`` (alive), ``/readyz`` (503 until the backend has loaded and warmed up), ``/metrics`` (Prometheus);
- JSON structured logs carrying a request id that is propagated across services (``X-Request-ID``);
- an upload size limit (413), contract errors as 422 with field paths, undecodable payloads as 400;
- an optional internal service token (``X-Service-Token``) on the ``/v1`` routes.

Routes stay thin: they translate HTTP into calls on the service's backend Protocol and nothing more.
"""

from __future__ import annotations

import contextvars
import json
import logging
import secrets
import sys
import threading
import time
import uuid
from collections.abc import Callable
from contextlib import asynccontextmanager
from typing import Any, Protocol, runtime_checkable

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from supermimic.codec import CodecError
from supermimic.contracts.errors import CommonCode
from supermimic.settings import ServiceSettings

request_id_var: contextvars.ContextVar[str] = contextvars.ContextVar("request_id", default="-")
REQUEST_ID_HEADER = "X-Request-ID"
SERVICE_TOKEN_HEADER = "X-Service-Token"
LEASE_TOKEN_HEADER = "X-Lease-Token"  # the fencing token of a job's lease on the robot it drives


# ---------------------------------------------------------------- errors


class ServiceError(Exception):
    """An error a route answers with ``{code, message, details}`` and the given HTTP status."""

    def __init__(self, status: int, code: str, message: str, details: dict[str, Any] | None = None):
        super().__init__(message)
        self.status, self.code, self.message, self.details = status, code, message, details or {}


class BackendMissing(ServiceError):
    """The configured backend cannot serve this call. Answered with 501, never with a fake success."""

    def __init__(self, what: str, hint: str = ""):
        super().__init__(501, CommonCode.BACKEND_MISSING, f"{what} is not available{': ' + hint if hint else ''}")


def error_response(status: int, code: str, message: str, details: dict[str, Any] | None = None) -> JSONResponse:
    return JSONResponse(status_code=status, content={"code": code, "message": message, "details": details or {}})


# ---------------------------------------------------------------- backends


@runtime_checkable
class Backend(Protocol):
    """What every service backend offers the plumbing: a name, a heavy load, and a warm-up inference."""

    name: str

    def load(self) -> None: ...

    def warmup(self) -> None: ...


# ---------------------------------------------------------------- logging


class JsonFormatter(logging.Formatter):
    def __init__(self, service: str):
        super().__init__()
        self.service = service

    def format(self, record: logging.LogRecord) -> str:
        entry = {
            "ts": round(record.created, 3),
            "level": record.levelname,
            "service": self.service,
            "logger": record.name,
            "request_id": request_id_var.get(),
            "msg": record.getMessage(),
        }
        extra = getattr(record, "fields", None)
        if isinstance(extra, dict):
            entry.update(extra)
        if record.exc_info:
            entry["exc"] = self.formatException(record.exc_info)
        return json.dumps(entry, default=str)


def configure_logging(service: str, level: str = "INFO") -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter(service))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())


# ---------------------------------------------------------------- middleware


class BodyLimitMiddleware:
    """413 for a body over the limit, by Content-Length when given, else while streaming."""

    def __init__(self, app: ASGIApp, max_bytes: int):
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        length = headers.get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            await _too_large(self.max_bytes)(scope, receive, send)
            return
        received = 0

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise _BodyTooLarge()
            return message

        try:
            await self.app(scope, limited_receive, send)
        except _BodyTooLarge:
            await _too_large(self.max_bytes)(scope, receive, send)


class _BodyTooLarge(Exception):
    pass


def _too_large(limit: int) -> JSONResponse:
    return error_response(413, CommonCode.PAYLOAD_TOO_LARGE, f"request body exceeds the upload limit of {limit} bytes")


# ---------------------------------------------------------------- app factory


class ServiceState:
    """Runtime state the plumbing tracks: the backend, whether it is ready, and why not."""

    def __init__(self, backend: Any | None):
        self.backend = backend
        self.ready = False
        self.load_error: str | None = None
        self.loaded_at: float | None = None


def create_service_app(
    name: str,
    settings: ServiceSettings,
    backend_factory: Callable[[ServiceSettings], Any] | None,
    routers: list[Any],
    version: str = "0.1.0",
    on_shutdown: Callable[[FastAPI], Any] | None = None,
) -> FastAPI:
    """A FastAPI app for one service.

    ``backend_factory(settings)`` is called at start-up and must fail fast (raise) on bad configuration, e.g. a
    missing checkpoint, so the process refuses to start. Its ``load()`` and ``warmup()`` then run in a thread while
    ``/healthz`` already answers; ``/readyz`` turns 200 when both are done.
    """
    configure_logging(name, settings.log_level)
    log = logging.getLogger(name)
    registry = CollectorRegistry()
    requests_total = Counter(
        "supermimic_requests_total", "HTTP requests", ["service", "route", "method", "status"], registry=registry
    )
    latency = Histogram(
        "supermimic_request_seconds",
        "HTTP request latency",
        ["service", "route", "method"],
        registry=registry,
        buckets=(0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120),
    )
    backend_info = Gauge("supermimic_backend_info", "Configured backend", ["service", "backend"], registry=registry)
    ready_gauge = Gauge("supermimic_ready", "1 when the backend is loaded and warm", ["service"], registry=registry)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        backend = backend_factory(settings) if backend_factory else None
        state = ServiceState(backend)
        app.state.service = state
        backend_name = getattr(backend, "name", "none")
        backend_info.labels(name, backend_name).set(1)

        def load() -> None:
            t0 = time.perf_counter()
            try:
                if backend is not None:
                    backend.load()
                    backend.warmup()
                state.ready, state.loaded_at = True, time.time()
                ready_gauge.labels(name).set(1)
                log.info("backend ready", extra={"fields": {"backend": backend_name, "load_s": time.perf_counter() - t0}})
            except Exception as exc:  # keep serving /healthz and report why /readyz is 503
                state.load_error = f"{type(exc).__name__}: {exc}"
                log.exception("backend failed to load")

        threading.Thread(target=load, name=f"{name}-load", daemon=True).start()
        yield
        if on_shutdown is not None:
            await on_shutdown(app)
        close = getattr(backend, "close", None)
        if callable(close):
            close()

    app = FastAPI(title=f"Super-Mimic {name}", version=version, lifespan=lifespan)
    app.state.settings = settings
    app.state.registry = registry

    @app.middleware("http")
    async def observe(request: Request, call_next):
        rid = request.headers.get(REQUEST_ID_HEADER) or uuid.uuid4().hex[:16]
        token = request_id_var.set(rid)
        t0 = time.perf_counter()
        try:
            if settings.service_token and request.url.path.startswith("/v1"):
                presented = (request.headers.get(SERVICE_TOKEN_HEADER) or "").encode()
                if not secrets.compare_digest(presented, settings.service_token.encode()):
                    response: Response = error_response(401, CommonCode.UNAUTHORIZED, "missing or invalid service token")
                else:
                    response = await call_next(request)
            else:
                response = await call_next(request)
        finally:
            request_id_var.reset(token)
        route = request.scope.get("route")
        path = getattr(route, "path", "unmatched")
        elapsed = time.perf_counter() - t0
        requests_total.labels(name, path, request.method, str(response.status_code)).inc()
        latency.labels(name, path, request.method).observe(elapsed)
        response.headers[REQUEST_ID_HEADER] = rid
        return response

    app.add_middleware(BodyLimitMiddleware, max_bytes=int(settings.max_upload_mb * 1024 * 1024))

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {"loc": ".".join(str(p) for p in e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
            for e in exc.errors()
        ]
        first = errors[0] if errors else {"loc": "", "msg": "invalid request"}
        return error_response(422, CommonCode.INVALID_REQUEST, f"{first['loc']}: {first['msg']}", {"errors": errors})

    @app.exception_handler(CodecError)
    async def _codec(_: Request, exc: CodecError) -> JSONResponse:
        return error_response(400, CommonCode.BAD_PAYLOAD, str(exc))

    @app.exception_handler(ServiceError)
    async def _service(_: Request, exc: ServiceError) -> JSONResponse:
        return error_response(exc.status, exc.code, exc.message, exc.details)

    @app.get("/healthz", tags=["ops"])
    async def healthz() -> dict[str, str]:
        return {"status": "alive", "service": name}

    @app.get("/readyz", tags=["ops"])
    async def readyz(request: Request) -> JSONResponse:
        state: ServiceState = request.app.state.service
        body = {"service": name, "backend": getattr(state.backend, "name", "none"), "ready": state.ready}
        if state.load_error:
            body["error"] = state.load_error
        return JSONResponse(status_code=200 if state.ready else 503, content=body)

    @app.get("/metrics", tags=["ops"])
    async def metrics() -> Response:
        return Response(generate_latest(registry), media_type=CONTENT_TYPE_LATEST)

    for router in routers:
        app.include_router(router)
    return app


def get_backend(request: Request) -> Any:
    """The loaded backend; 503 while it is still loading (or failed to load)."""
    state: ServiceState = request.app.state.service
    if not state.ready:
        reason = state.load_error or "backend is still loading"
        raise ServiceError(503, CommonCode.NOT_READY, reason)
    return state.backend
