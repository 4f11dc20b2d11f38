"""Times as the API and the exports give them: ISO 8601 with their UTC offset.

The database keeps times in UTC; SQLite gives them back without an offset (PostgreSQL with one),
so a time is marked UTC where it has none before it is written out.
"""

from __future__ import annotations

from datetime import UTC, datetime


def as_utc(value: datetime) -> datetime:
    """``value`` with its offset: a time without one is UTC."""
    return value if value.tzinfo is not None else value.replace(tzinfo=UTC)


def utc_iso(value: datetime | None) -> str | None:
    """``value`` as ISO 8601 with its offset (``+00:00``), or ``None``."""
    return None if value is None else as_utc(value).isoformat()
