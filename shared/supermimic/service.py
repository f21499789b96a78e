"""Service plumbing every Super-Mimic process shares.

``create_service_app`` builds a FastAPI app with:
- ``/healthz`` (alive), ``/readyz`` (503 until the backend has loaded and warmed up), ``/metrics`` (Prometheus);
- JSON structured logs carrying a request id that is propagated across services (``X-Request-ID``);
- an upload size limit (413), contract errors as 422 with field paths, undecodable payloads as 400;
- an optional internal service token (``X-Service-Token``) on the ``/v1`` routes;
- one error body for every error, the framework's own (unknown route 404, wrong method 405 with an ``Allow`` that
  lists every method of the path) included, and an OpenAPI document that declares it for every status a route can
  answer: the plumbing's (400, 401, 413, 422, 503) here, each route's own with ``responses=errors(...)``.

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
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from fastapi.routing import iter_route_contexts
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from pydantic import BaseModel
from starlette.convertors import Convertor, register_url_convertor
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from supermimic.abandon import WorkAbandoned, stop_flag
from supermimic.abandon import check_abandoned as check_abandoned  # re-exported: the routes' work checks it
from supermimic.codec import CodecError
from supermimic.contracts.common import ErrorBody
from supermimic.contracts.errors import CommonCode
from supermimic.settings import ServiceSettings

request_id_var: contextvars.ContextVar[str] = contextvars.ContextVar("request_id", default="-")
REQUEST_ID_HEADER = "X-Request-ID"
SERVICE_TOKEN_HEADER = "X-Service-Token"
LEASE_TOKEN_HEADER = "X-Lease-Token"  # the fencing token of a job's lease on the robot it drives
TIMEOUT_HEADER = "X-Timeout-S"  # seconds the caller waits for the answer, counted from when the service receives it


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


def error_response(status: int, code: str, message: str, details: dict[str, Any] | None = None,
                   headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse(status_code=status, content={"code": code, "message": message, "details": details or {}},
                        headers=headers)


ERROR_MEANING = {
    400: "the payload does not decode (a blob, a video, an image) or breaks a rule the schema cannot state",
    401: "missing or invalid credentials",
    403: "refused: a cookie-authenticated request without its CSRF token, or from another origin",
    404: "no such resource",
    405: "the path does not support this method (Allow lists those it does)",
    409: "conflicts with the resource's state",
    413: "the request body exceeds the upload limit",
    422: "the request breaks the contract or a rule of this operation (details.errors names the fields)",
    428: "a precondition header is required",
    429: "too busy: retry after Retry-After seconds",
    501: "the configured backend cannot serve this operation",
    502: "the model server behind this service failed or answered out of contract",
    503: "the backend is still loading, or failed to load",
}


def errors(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` for a route: these statuses answer with the shared error body."""
    return {status: {"model": ErrorBody, "description": ERROR_MEANING[status]} for status in statuses}


class IdConvertor(Convertor[str]):
    """A resource id in a path (``/v1/jobs/{job_id:id}``): letters, digits, ``_`` and ``-``. It keeps ``:verb``
    suffixes (``/v1/jobs/{id}:cancel``) out of the id, so each path routes, and answers 405, as documented."""

    regex = "[A-Za-z0-9_-]+"

    def convert(self, value: str) -> str:
        return value

    def to_string(self, value: str) -> str:
        return value


register_url_convertor("id", IdConvertor())


# ---------------------------------------------------------------- work whose caller has gone

ABANDON_POLL_S = 0.1  # how often a watched request checks its caller, s: the longest work runs on after it left


def caller_deadline(request: Request) -> float | None:
    """The ``time.monotonic()`` after which the caller no longer waits (``X-Timeout-S``), None without one."""
    raw = request.headers.get(TIMEOUT_HEADER, "")
    try:
        seconds = float(raw)
    except ValueError:
        return None
    return time.monotonic() + seconds if seconds > 0 else None


async def run_abandonable(request: Request, fn: Callable[..., Any], *args: Any, poll_s: float = ABANDON_POLL_S) -> Any:
    """``fn(*args)`` in a worker thread while its caller is watched: when the client disconnects, or its
    ``X-Timeout-S`` passes, the work is told to stop (``check_abandoned`` raises at its next frame), counted in
    ``supermimic_requests_abandoned_total`` and logged, and the request answers 503 ``request_abandoned`` (which
    nobody reads when the client has gone). A thread cannot be killed: the work stops at its next check."""
    import asyncio

    stop = threading.Event()
    context = contextvars.copy_context()
    context.run(stop_flag.set, stop)
    deadline = caller_deadline(request)
    t0 = time.monotonic()
    watch: CallerWatch | None = request.scope.get(DISCONNECTED_KEY)
    if watch is not None:
        watch.start()  # the handler holds its body: from here a message can only say the client has gone
    work = asyncio.ensure_future(asyncio.to_thread(context.run, fn, *args))
    reason: str | None = None
    while reason is None:
        done, _ = await asyncio.wait({work}, timeout=poll_s)
        if done:
            return work.result()
        if (watch.gone.is_set() if watch is not None else await request.is_disconnected()):
            reason = "disconnected"
        elif deadline is not None and time.monotonic() > deadline:
            reason = "deadline"
    stop.set()
    try:
        await work  # until the work reaches its next check_abandoned
    except WorkAbandoned:
        pass
    route = getattr(request.scope.get("route"), "path", request.url.path)
    abandoned = getattr(request.app.state, "abandoned", None)
    if abandoned is not None:
        abandoned.labels(route, reason).inc()
    logging.getLogger("supermimic.service").warning("request abandoned: work stopped", extra={"fields": {
        "route": route, "reason": reason, "after_s": round(time.monotonic() - t0, 3)}})
    raise ServiceError(503, CommonCode.REQUEST_ABANDONED, f"the caller went away ({reason}): the work was stopped")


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


DISCONNECTED_KEY = "supermimic.caller"  # scope key: the request's ``CallerWatch``


class CallerWatch:
    """Whether the client of one request has gone. Once the body has been read, the server's next message can only
    be ``http.disconnect``, so ``start`` (called by the app once it holds the body) waits for it in a listener; a
    later ``receive`` of the app gets the same disconnect."""

    def __init__(self, receive: Receive):
        import asyncio

        self._receive = receive
        self.gone = asyncio.Event()
        self.listener: asyncio.Future[None] | None = None

    def start(self) -> None:
        import asyncio

        if self.listener is None and not self.gone.is_set():
            self.listener = asyncio.ensure_future(self._listen())

    async def _listen(self) -> None:
        while (await self._receive())["type"] != "http.disconnect":
            pass  # the rest of a body the app did not read
        self.gone.set()

    async def receive(self) -> Message:
        if self.listener is not None:
            await self.gone.wait()
            return {"type": "http.disconnect"}
        message = await self._receive()
        if message["type"] == "http.disconnect":
            self.gone.set()
        elif message["type"] == "http.request" and not message.get("more_body", False):
            self.start()
        return message

    def stop(self) -> None:
        if self.listener is not None:
            self.listener.cancel()


class DisconnectWatch:
    """Gives every HTTP request a ``CallerWatch`` (``scope[DISCONNECTED_KEY]``). ``Request.is_disconnected`` alone
    cannot see a client leave from inside the app: ``BaseHTTPMiddleware`` stands between the route and the server's
    channel, so this sits outermost."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        watch = CallerWatch(receive)
        scope[DISCONNECTED_KEY] = watch
        try:
            await self.app(scope, watch.receive, send)
        finally:
            watch.stop()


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
    public_auth: bool = False,
) -> FastAPI:
    """A FastAPI app for one service.

    ``backend_factory(settings)`` is called at start-up and must fail fast (raise) on bad configuration, e.g. a
    missing checkpoint, so the process refuses to start. Its ``load()`` and ``warmup()`` then run in a thread while
    ``/healthz`` already answers; ``/readyz`` turns 200 when both are done. ``public_auth``: the routes check
    credentials of their own (the coordinator's API keys), so 401 is declared on them.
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
    # The autoscaling signal of a synchronous service (perception): requests it is serving now, /v1 only.
    in_flight = Gauge("supermimic_requests_in_flight", "/v1 requests being served now", ["service"], registry=registry)
    abandoned = Counter("supermimic_requests_abandoned", "requests whose work stopped because the caller went away "
                        "(reason: disconnected, or deadline: past its X-Timeout-S)", ["service", "route", "reason"],
                        registry=registry)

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
    app.state.abandoned = _Labelled(abandoned, name)

    @app.middleware("http")
    async def observe(request: Request, call_next):
        rid = request.headers.get(REQUEST_ID_HEADER) or uuid.uuid4().hex[:16]
        token = request_id_var.set(rid)
        t0 = time.perf_counter()
        counted = request.url.path.startswith("/v1")
        if counted:
            in_flight.labels(name).inc()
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
            if counted:
                in_flight.labels(name).dec()
        route = request.scope.get("route")
        path = getattr(route, "path", "unmatched")
        elapsed = time.perf_counter() - t0
        requests_total.labels(name, path, request.method, str(response.status_code)).inc()
        latency.labels(name, path, request.method).observe(elapsed)
        response.headers[REQUEST_ID_HEADER] = rid
        return response

    app.add_middleware(BodyLimitMiddleware, max_bytes=int(settings.max_upload_mb * 1024 * 1024))
    app.add_middleware(DisconnectWatch)  # outermost: it sees the server's own channel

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

    @app.exception_handler(StarletteHTTPException)
    async def _framework(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        """The framework's own errors (no such route, wrong method, a body that is not multipart) in the shared
        body; a 405's ``Allow`` lists every method the path has, not only the first route's."""
        headers = dict(exc.headers or {})
        code = {404: CommonCode.NOT_FOUND, 405: CommonCode.METHOD_NOT_ALLOWED}.get(exc.status_code,
                                                                                CommonCode.BAD_PAYLOAD)
        if exc.status_code == 405:
            headers["Allow"] = ", ".join(allowed_methods(request.app, request.scope))
        return error_response(exc.status_code, code, str(exc.detail), headers=headers)

    @app.get("/healthz", tags=["ops"], response_model=Health)
    async def healthz() -> Health:
        return Health(status="alive", service=name)

    @app.get("/readyz", tags=["ops"], response_model=Readiness,
             responses={503: {"model": Readiness, "description": ERROR_MEANING[503]}})
    async def readyz(request: Request) -> JSONResponse:
        state: ServiceState = request.app.state.service
        body = Readiness(service=name, backend=getattr(state.backend, "name", "none"), ready=state.ready,
                         error=state.load_error)
        return JSONResponse(status_code=200 if state.ready else 503, content=body.model_dump(exclude_none=True))

    @app.get("/metrics", tags=["ops"], response_class=PlainTextResponse,
             responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}},
                              "description": "Prometheus text exposition format"}})
    async def metrics() -> Response:
        return Response(generate_latest(registry), media_type=CONTENT_TYPE_LATEST)

    for router in routers:
        app.include_router(router)
    authenticated = bool(settings.service_token) or public_auth

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            doc = get_openapi(title=app.title, version=app.version, routes=app.routes)
            waits = {(m, r.path_format or "") for r in iter_route_contexts(app.routes)
                     if _needs_backend(getattr(r, "dependant", None)) for m in r.methods or ()}
            app.openapi_schema = declare_plumbing_errors(doc, authenticated, waits)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


class _Labelled:
    """A metric with its ``service`` label already given."""

    def __init__(self, metric: Any, service: str):
        self.metric, self.service = metric, service

    def labels(self, *values: str) -> Any:
        return self.metric.labels(self.service, *values)


class Health(BaseModel):
    status: str
    service: str


class Readiness(BaseModel):
    service: str
    backend: str
    ready: bool
    error: str | None = None


def allowed_methods(app: FastAPI, scope: Scope) -> list[str]:
    """Every method some route of the app serves on this request's path."""
    methods: set[str] = set()
    for route in iter_route_contexts(app.routes):
        match, _ = route.matches({**scope, "method": "__none__"})
        if match in (Match.PARTIAL, Match.FULL):
            methods |= set(route.methods or ()) - {"HEAD"}
    return sorted(methods)


def _needs_backend(dependant: Any) -> bool:
    """Does the route depend on ``get_backend`` (and so answer 503 while it loads)?"""
    if dependant is None:
        return False
    return any(d.call is get_backend or _needs_backend(d) for d in dependant.dependencies)


def declare_plumbing_errors(doc: dict[str, Any], authenticated: bool,
                            waits_for_backend: set[tuple[str, str]]) -> dict[str, Any]:
    """What the plumbing may answer on every ``/v1`` operation, declared with the shared error body: 401 (when the
    routes need credentials), 422 (a contract error; FastAPI's own schema of it replaced), 503 (on the operations
    that wait for the backend), and for an operation with a body 400 (it does not decode) and 413 (too large)."""
    ref = {"$ref": "#/components/schemas/ErrorBody"}
    doc.setdefault("components", {}).setdefault("schemas", {})["ErrorBody"] = ErrorBody.model_json_schema(
        ref_template="#/components/schemas/{model}")
    for path, operations in doc.get("paths", {}).items():
        for method, op in operations.items():
            responses = op.setdefault("responses", {})
            statuses = {"422"} if "422" in responses or op.get("parameters") or "requestBody" in op else set()
            if path.startswith("/v1"):
                statuses |= {"401"} if authenticated else set()
                statuses |= {"503"} if (method.upper(), path) in waits_for_backend else set()
                statuses |= {"400", "413"} if "requestBody" in op else set()
            for status in statuses:
                responses[status] = {"description": responses.get(status, {}).get("description")
                                     or ERROR_MEANING[int(status)], "content": {"application/json": {"schema": ref}}}
            for status, answer in responses.items():  # a route's own errors(...) point at the same schema
                if status[:1] in "45" and "application/json" in answer.get("content", {}):
                    answer["content"]["application/json"]["schema"] = ref
    for unused in ("HTTPValidationError", "ValidationError"):
        doc["components"]["schemas"].pop(unused, None)
    return doc


def get_backend(request: Request) -> Any:
    """The loaded backend; 503 while it is still loading (or failed to load)."""
    state: ServiceState = request.app.state.service
    if not state.ready:
        reason = state.load_error or "backend is still loading"
        raise ServiceError(503, CommonCode.NOT_READY, reason)
    return state.backend
