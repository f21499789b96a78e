"""Work whose caller has gone stops: the cancel flag that long, frame-by-frame work checks between frames.

``supermimic.service.run_abandonable`` runs a request's work in a thread with a flag of its own and sets it when the
client disconnects or its ``X-Timeout-S`` passes; the work calls ``check_abandoned()`` between frames (decoding,
hand landmarks, tracking) and stops there. Plain functions on arrays stay plain: outside a watched request the check
is a no-op, so benches and tests call them directly. No FastAPI here, so algorithms can import it.
"""

from __future__ import annotations

import contextvars
import threading


class WorkAbandoned(Exception):
    """Raised by ``check_abandoned`` inside work whose caller has gone; ``run_abandonable`` catches it."""


stop_flag: contextvars.ContextVar[threading.Event | None] = contextvars.ContextVar("work_stop", default=None)


def check_abandoned() -> None:
    """Call between the frames of long work: raises ``WorkAbandoned`` once the caller of the request it serves has
    gone. A no-op outside ``run_abandonable``."""
    stop = stop_flag.get()
    if stop is not None and stop.is_set():
        raise WorkAbandoned()
