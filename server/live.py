"""Live updates for the browser pages: one hub, fanned out to Server-Sent-Event streams.

Publishers run on any thread (the supervisor's reader thread sends telemetry, request handlers
announce changes); each subscriber is an asyncio queue on the server's event loop. A slow or
stalled browser never slows anyone else: when its queue is full the oldest event is dropped
(telemetry is a stream of snapshots, and a ``changed`` event only asks the page to re-read).

Event types (the ``type`` field; the SSE ``event:`` name is the same):

* ``hello``: sent first on every connection (and so again after a reconnect): what the console
  needs to draw (EVIC's thresholds, the control process's status).
* ``telemetry``: the running trial's board twist, partner wrench, base twist and mode, at most
  ``telemetry_hz`` per second per browser.
* ``changed``: something was stored (a trial started or ended, a session advanced, a survey
  arrived); ``session_id`` and ``trial_key`` when known. The page re-reads what it shows. A
  participant's page gets the bare event: no other participant's trial key or session.
* ``safety``: a safety event from the control process.

A stream may ask for some types only (``GET /api/live?events=changed``: a script that waits for
a trial's end, :meth:`server.client.ComanipClient.wait_trial`, gets no telemetry); ``hello`` is
always sent.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

from sse_starlette import EventSourceResponse, ServerSentEvent

from control.runtime import messages as m

KEEPALIVE_S = 15.0
EVENT_TYPES = ("telemetry", "changed", "safety")


@dataclass(eq=False)
class Subscriber:
    """One browser's stream. ``audience`` ``participant`` receives only ``changed`` events."""

    loop: asyncio.AbstractEventLoop
    audience: str = "operator"
    # The event types it wants (None: all); a script waiting for a trial's end takes ``changed`` only.
    types: frozenset[str] | None = None
    queue: asyncio.Queue[dict[str, Any]] = field(default_factory=lambda: asyncio.Queue(maxsize=256))
    dropped: int = 0

    def offer(self, event: dict[str, Any]) -> None:
        """Runs on the event loop."""
        while True:
            try:
                self.queue.put_nowait(event)
                return
            except asyncio.QueueFull:
                with contextlib.suppress(asyncio.QueueEmpty):
                    self.queue.get_nowait()
                    self.dropped += 1


class LiveHub:
    def __init__(self, telemetry_hz: float = 30.0) -> None:
        self.period = 1.0 / telemetry_hz
        self._subscribers: set[Subscriber] = set()
        self._lock = threading.Lock()
        self._last_telemetry = 0.0
        self.published = 0

    @property
    def subscribers(self) -> int:
        with self._lock:
            return len(self._subscribers)

    def publish(self, event: dict[str, Any]) -> None:
        """Send an event to every subscriber; safe to call from any thread."""
        with self._lock:
            targets = list(self._subscribers)
        self.published += 1
        bare = {"type": "changed"}  # what a participant's page is told: re-read, nothing else
        kind = event.get("type")
        for sub in targets:
            if (sub.audience == "participant" and kind != "changed") or (sub.types is not None and kind not in sub.types):
                continue
            with contextlib.suppress(RuntimeError):  # its loop has closed: it is going away
                sub.loop.call_soon_threadsafe(sub.offer, bare if sub.audience == "participant" else event)

    def changed(self, **what: Any) -> None:
        self.publish({"type": "changed", **what})

    def on_control_event(self, event: Any) -> None:
        """The control process's events (from the supervisor's thread), as browser events."""
        if isinstance(event, m.Telemetry):
            now = time.monotonic()
            if now - self._last_telemetry < self.period:
                return
            self._last_telemetry = now
            self.publish({"type": "telemetry", **event.model_dump(exclude={"v", "type"})})
        elif isinstance(event, m.SafetyEventMsg):
            self.publish({"type": "safety", **event.model_dump(exclude={"v", "type"})})
        elif isinstance(event, (m.TrialStarted, m.TrialEnded)):
            self.changed(trial_key=event.trial_id)

    def subscribe(self, audience: str = "operator", types: frozenset[str] | None = None) -> Subscriber:
        sub = Subscriber(asyncio.get_running_loop(), audience, types)
        with self._lock:
            self._subscribers.add(sub)
        return sub

    def unsubscribe(self, sub: Subscriber) -> None:
        with self._lock:
            self._subscribers.discard(sub)

    async def stream(self, sub: Subscriber, hello: dict[str, Any]) -> AsyncIterator[ServerSentEvent]:
        """The events of one subscription, ``hello`` first. The response
        (:func:`event_stream`) sends the keep-alives, notices a browser that went away, and ends
        every stream when the server shuts down (an open stream no longer holds a restart up)."""
        try:
            yield sse({"type": "hello", **hello}, retry_ms=1000)
            while True:
                yield sse(await sub.queue.get())
        finally:
            self.unsubscribe(sub)


SSE_HEADERS = {"Cache-Control": "no-store", "X-Accel-Buffering": "no"}


def event_stream(events: AsyncIterator[ServerSentEvent]) -> EventSourceResponse:
    """The SSE response of a stream: sse-starlette's, with comment keep-alives every
    :data:`KEEPALIVE_S` and a prompt end on shutdown."""
    return EventSourceResponse(events, headers=SSE_HEADERS, ping=KEEPALIVE_S, sep="\n", shutdown_grace_period=0.5)


def sse(event: dict[str, Any], *, retry_ms: int | None = None) -> ServerSentEvent:
    """One Server-Sent Event (``event:`` is the event's ``type``, ``data:`` its JSON)."""
    return ServerSentEvent(data=json.dumps(event, separators=(",", ":"), default=str), event=str(event.get("type", "message")), retry=retry_ms, sep="\n")
