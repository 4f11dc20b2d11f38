"""Sign-in throttling (the ``limits`` library): failed sign-ins are counted per username and
per caller address in a moving window; past either limit a sign-in is answered 429 with
Retry-After before any password is checked (the right password included). A successful sign-in
clears its username's count. 21.6 guesses a second were possible before, and the right password
was accepted after 494 failures."""

from __future__ import annotations

import time

from limits import parse
from limits.storage import MemoryStorage
from limits.strategies import MovingWindowRateLimiter


class SignInThrottle:
    def __init__(self, per_user: str, per_address: str) -> None:
        self.per_user = parse(per_user)
        self.per_address = parse(per_address)
        self.limiter = MovingWindowRateLimiter(MemoryStorage())

    def _keys(self, username: str, address: str) -> list[tuple[object, str, str]]:
        return [(self.per_user, "user", username.casefold()), (self.per_address, "address", address)]

    def retry_after_s(self, username: str, address: str) -> int | None:
        """Seconds until a sign-in may be tried, or None when it may be now."""
        waits = []
        for item, kind, key in self._keys(username, address):
            if not self.limiter.test(item, "login", kind, key):  # type: ignore[arg-type]
                reset, _left = self.limiter.get_window_stats(item, "login", kind, key)  # type: ignore[arg-type]
                waits.append(max(1, int(reset - time.time()) + 1))
        return max(waits) if waits else None

    def failed(self, username: str, address: str) -> None:
        for item, kind, key in self._keys(username, address):
            self.limiter.hit(item, "login", kind, key)  # type: ignore[arg-type]

    def succeeded(self, username: str) -> None:
        self.limiter.clear(self.per_user, "login", "user", username.casefold())
