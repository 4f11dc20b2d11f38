"""Live updates for the browser pages: one hub, fanned out to Server-Sent-Event streams.

Publishers run on any thread (the supervisor's reader thread sends telemetry, request handlers
announce changes); each event is encoded once and handed to the server's event loop once, which
gives it to every subscriber. A slow or stalled browser never slows anyone else: it keeps only
the newest telemetry snapshot it has not sent, and at most 64 other events (the oldest dropped: a
``changed`` event only asks the page to re-read). Streams are capped per operator (16), per
participant link (4) and in all (256), and hold no database connection; a revoked link's streams
end at once.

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
from collections import deque
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

from sse_starlette import EventSourceResponse, ServerSentEvent

from control.runtime import messages as m

KEEPALIVE_S = 15.0
EVENT_TYPES = ("telemetry", "changed", "safety")


# How many streams may be open at once: per operator, per participant link, and in all. A stream
# past a cap is refused 429 (a tab left open per console is a handful; hundreds are an attack).
MAX_STREAMS_PER_OPERATOR = 16
MAX_STREAMS_PER_PARTICIPANT = 4
MAX_STREAMS = 256
PENDING = 64  # ``changed`` and ``safety`` events kept for a subscriber that has not read them


class StreamLimit(Exception):
    """Too many streams open for this caller, or for the server."""


@dataclass(eq=False)
class Subscriber:
    """One browser's stream. ``audience`` ``participant`` receives only ``changed`` events.

    Telemetry is coalesced: a subscriber keeps only the newest snapshot it has not sent (a slow
    reader gets fewer, never older ones); other events wait in order, the oldest dropped past
    :data:`PENDING`. Nothing a subscriber does blocks the publisher or any other subscriber."""

    loop: asyncio.AbstractEventLoop
    audience: str = "operator"
    # The event types it wants (None: all); a script waiting for a trial's end takes ``changed`` only.
    types: frozenset[str] | None = None
    owner: str = ""  # "operator:ID" or "participant:ID" (the stream caps and a revoked link's close)
    pending: deque[tuple[dict[str, Any], ServerSentEvent]] = field(default_factory=lambda: deque(maxlen=PENDING))
    telemetry: tuple[dict[str, Any], ServerSentEvent] | None = None
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    closed: bool = False
    dropped: int = 0

    def offer(self, event: dict[str, Any], encoded: ServerSentEvent) -> None:
        """Runs on the event loop."""
        if event.get("type") == "telemetry":
            if self.telemetry is not None:
                self.dropped += 1  # superseded by a newer snapshot
            self.telemetry = (event, encoded)
        else:
            if len(self.pending) == self.pending.maxlen:
                self.dropped += 1
            self.pending.append((event, encoded))
        self.wake.set()

    def take(self) -> tuple[dict[str, Any], ServerSentEvent] | None:
        """The next event to send, if one waits: changes first, then the newest telemetry."""
        if self.pending:
            return self.pending.popleft()
        if self.telemetry is not None:
            out, self.telemetry = self.telemetry, None
            return out
        return None

    def drain(self) -> list[dict[str, Any]]:
        """Every waiting event (tests and diagnostics)."""
        out = []
        while (item := self.take()) is not None:
            out.append(item[0])
        return out

    def close(self) -> None:
        """Runs on the event loop: the stream ends after what it is sending."""
        self.closed = True
        self.wake.set()

    async def next(self) -> ServerSentEvent | None:
        while not self.closed:
            item = self.take()
            if item is not None:
                return item[1]
            self.wake.clear()
            await self.wake.wait()
        return None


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
        """Send an event to every subscriber; safe to call from any thread. It is encoded once,
        and each event loop is called once, whatever the number of subscribers."""
        with self._lock:
            targets = list(self._subscribers)
        self.published += 1
        if not targets:
            return
        bare = {"type": "changed"}  # what a participant's page is told: re-read, nothing else
        encoded = (event, sse(event))
        encoded_bare = (bare, sse(bare))
        loops: dict[asyncio.AbstractEventLoop, list[Subscriber]] = {}
        for sub in targets:
            loops.setdefault(sub.loop, []).append(sub)
        for loop, subs in loops.items():
            with contextlib.suppress(RuntimeError):  # its loop has closed: they are going away
                loop.call_soon_threadsafe(self._fanout, subs, encoded, encoded_bare)

    @staticmethod
    def _fanout(
        subs: list[Subscriber],
        encoded: tuple[dict[str, Any], ServerSentEvent],
        encoded_bare: tuple[dict[str, Any], ServerSentEvent],
    ) -> None:
        kind = encoded[0].get("type")
        for sub in subs:
            if (sub.audience == "participant" and kind != "changed") or (
                sub.types is not None and kind not in sub.types
            ):
                continue
            sub.offer(*(encoded_bare if sub.audience == "participant" else encoded))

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

    def subscribe(self, audience: str = "operator", types: frozenset[str] | None = None, owner: str = "") -> Subscriber:
        """A new subscriber on the running event loop.

        Raises:
            StreamLimit: ``owner`` (or the server) has as many streams open as it may.
        """
        sub = Subscriber(asyncio.get_running_loop(), audience, types, owner)
        cap = MAX_STREAMS_PER_PARTICIPANT if audience == "participant" else MAX_STREAMS_PER_OPERATOR
        with self._lock:
            if len(self._subscribers) >= MAX_STREAMS:
                raise StreamLimit(f"the server has {MAX_STREAMS} live streams open, as many as it serves; close some")
            if owner and sum(1 for s in self._subscribers if s.owner == owner) >= cap:
                raise StreamLimit(
                    f"{cap} live streams are open for this {'link' if audience == 'participant' else 'operator'} "
                    "already; close one (another tab or console)"
                )
            self._subscribers.add(sub)
        return sub

    def unsubscribe(self, sub: Subscriber) -> None:
        with self._lock:
            self._subscribers.discard(sub)

    def close_owner(self, owner: str) -> int:
        """End every stream of ``owner`` (a revoked participant link); safe from any thread."""
        with self._lock:
            subs = [s for s in self._subscribers if s.owner == owner]
        for sub in subs:
            with contextlib.suppress(RuntimeError):
                sub.loop.call_soon_threadsafe(sub.close)
        return len(subs)

    async def stream(self, sub: Subscriber, hello: dict[str, Any]) -> AsyncIterator[ServerSentEvent]:
        """The events of one subscription, ``hello`` first. The response
        (:func:`event_stream`) sends the keep-alives, notices a browser that went away, and ends
        every stream when the server shuts down (an open stream no longer holds a restart up)."""
        try:
            yield sse({"type": "hello", **hello}, retry_ms=1000)
            while (event := await sub.next()) is not None:
                yield event
        finally:
            self.unsubscribe(sub)


SSE_HEADERS = {"Cache-Control": "no-store", "X-Accel-Buffering": "no"}


def event_stream(events: AsyncIterator[ServerSentEvent]) -> EventSourceResponse:
    """The SSE response of a stream: sse-starlette's, with comment keep-alives every
    :data:`KEEPALIVE_S` and a prompt end on shutdown."""
    return EventSourceResponse(events, headers=SSE_HEADERS, ping=KEEPALIVE_S, sep="\n", shutdown_grace_period=0.5)


def sse(event: dict[str, Any], *, retry_ms: int | None = None) -> ServerSentEvent:
    """One Server-Sent Event (``event:`` is the event's ``type``, ``data:`` its JSON)."""
    return ServerSentEvent(
        data=json.dumps(event, separators=(",", ":"), default=str),
        event=str(event.get("type", "message")),
        retry=retry_ms,
        sep="\n",
    )
