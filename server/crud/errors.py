"""Protocol errors, mapped to HTTP statuses by the app (and to messages by the CLI)."""

from __future__ import annotations


class ProtocolViolation(Exception):
    status = 400

    def __init__(self, message: str, **detail: object) -> None:
        super().__init__(message)
        self.detail = detail


class NotFound(ProtocolViolation):
    status = 404


class Conflict(ProtocolViolation):
    """The request is well formed but the protocol's state does not allow it (409)."""

    status = 409


class Invalid(ProtocolViolation):
    status = 422


class Unavailable(ProtocolViolation):
    """The control process cannot do it now (503)."""

    status = 503
