"""Request bodies the API will read: bounded in size, and JSON that is JSON.

Every body under ``/api/`` is read up to :data:`MAX_BODY_BYTES` (a larger one is answered 413
before a route sees it: eight 100 MB bodies made the whole API unresponsive); a JSON body must
hold no ``NaN``/``Infinity`` (not JSON numbers, and nothing the study stores may be one) and no
lone surrogate (text no database can store); either is answered 422 with where it was found.
Any body that is JSON is checked, whatever its media type (``application/merge-patch+json``,
any ``+json``, none); a body not all there within :data:`BODY_TIMEOUT_S` is answered 408.
The E-STOP is exempt: it reads what it needs itself and accepts anything
(:mod:`server.core.estop`).
"""

from __future__ import annotations

import asyncio
import json
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

MAX_BODY_BYTES = 1024 * 1024
BODY_TIMEOUT_S = 30.0  # the whole body must have arrived by then (answered 408)
EXEMPT = ("/api/control/estop",)


class BodyError(ValueError):
    pass


def _constant(name: str) -> Any:
    raise BodyError(f"{name} is not a JSON number")


def check_json(body: bytes) -> None:
    """Raise :class:`BodyError` for non-finite numbers or lone surrogates; malformed JSON is
    left to the route (which answers 422 as before)."""
    try:
        data = json.loads(body, parse_constant=_constant)
    except BodyError:
        raise
    except (ValueError, RecursionError):
        return
    stack: list[tuple[Any, str]] = [(data, "body")]
    while stack:
        value, where = stack.pop()
        if isinstance(value, str):
            _text(value, where)
        elif isinstance(value, dict):
            for k, v in value.items():
                _text(k, f"{where} (a key)")
                stack.append((v, f"{where}.{k}"))
        elif isinstance(value, list):
            stack.extend((v, f"{where}[{i}]") for i, v in enumerate(value))


def _text(value: str, where: str) -> None:
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        raise BodyError(f"{where}: a lone surrogate (\\ud800-\\udfff) is not text") from None


class BodyGuard:
    """ASGI middleware (see the module docstring)."""

    def __init__(self, app: ASGIApp, max_bytes: int = MAX_BODY_BYTES) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] != "http"
            or scope["method"] in ("GET", "HEAD", "OPTIONS", "DELETE")
            or not scope["path"].startswith("/api/")
            or scope["path"] in EXEMPT
        ):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        declared = headers.get("content-length", "")
        if declared.isdigit() and int(declared) > self.max_bytes:
            await _answer(send, 413, f"request body over {self.max_bytes} bytes")
            return
        body = bytearray()
        deadline = asyncio.get_running_loop().time() + BODY_TIMEOUT_S
        while True:
            try:
                message = await asyncio.wait_for(receive(), max(0.0, deadline - asyncio.get_running_loop().time()))
            except TimeoutError:  # a body trickling in (or never coming) holds nothing of the server's
                await _answer(send, 408, f"the request body did not arrive within {BODY_TIMEOUT_S:.0f} s")
                return
            if message["type"] == "http.disconnect":
                return
            body += message.get("body", b"")
            if len(body) > self.max_bytes:
                await _answer(send, 413, f"request body over {self.max_bytes} bytes")
                return
            if not message.get("more_body", False):
                break
        if body:  # whatever its media type says (application/merge-patch+json, any +json, none): JSON is checked
            try:
                check_json(bytes(body))
            except BodyError as exc:
                await _answer(send, 422, str(exc))
                return
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": bytes(body), "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


async def _answer(send: Send, status: int, detail: str) -> None:
    payload = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(payload)).encode())],
        }
    )
    await send({"type": "http.response.body", "body": payload})
