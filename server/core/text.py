"""Text that must fit a column."""

from __future__ import annotations


def fit(text: str, limit: int) -> str:
    """``text`` within ``limit`` characters (cut with an ellipsis)."""
    return text if len(text) <= limit else text[: limit - 1] + "…"
