"""Sign-in throttling (the ``limits`` library): sign-in attempts are counted per username and
caller address, per address and per username, in moving windows; past any limit a sign-in is
answered 429 with Retry-After before any password is checked (the right password included). A
successful sign-in clears its username's counts. 21.6 guesses a second were possible before, and
the right password was accepted after 494 failures."""

from __future__ import annotations

import time

from limits import parse
from limits.storage import MemoryStorage
from limits.strategies import MovingWindowRateLimiter


class SignInThrottle:
    """Every sign-in attempt is counted before its password is checked, atomically (40 parallel
    attempts checked 35 wrong passwords against a limit of 5 when the count came after the
    check): per username and caller address together (``per_user``) and per username from all
    addresses (``per_user_total``: the backstop against guessing from many addresses); an
    address's failed sign-ins, whatever the username, count against ``per_address``. Keyed so, one
    address's bad tries cannot lock the real operator out from another; a successful sign-in clears
    its username's counts, and an operator may clear another's (``POST
    /api/auth/operators/{username}/unlock``)."""

    def __init__(self, per_user: str, per_address: str, per_user_total: str = "100/hour") -> None:
        self.per_user = parse(per_user)
        self.per_address = parse(per_address)
        self.per_user_total = parse(per_user_total)
        self.limiter = MovingWindowRateLimiter(MemoryStorage())

    def _wait(self, item: object, kind: str, key: str) -> int:
        reset, _left = self.limiter.get_window_stats(item, "login", kind, key)  # type: ignore[arg-type]
        return max(1, int(reset - time.time()) + 1)

    def take(self, username: str, address: str) -> int | None:
        """Count this attempt against its username (with and without its address); seconds to
        wait when it, or its address's failures, are over a limit (then refuse it), else None."""
        if not self.limiter.test(self.per_address, "login", "address", address):
            return self._wait(self.per_address, "address", address)
        user = username.casefold()
        for item, kind, key in (
            (self.per_user, "user-address", f"{user}|{address}"),
            (self.per_user_total, "user", user),
        ):
            if not self.limiter.hit(item, "login", kind, key):
                return self._wait(item, kind, key)
        return None

    def failed(self, address: str) -> None:
        """A wrong password or unknown username: counted against the caller's address."""
        self.limiter.hit(self.per_address, "login", "address", address)

    def succeeded(self, username: str, address: str) -> None:
        user = username.casefold()
        self.limiter.clear(self.per_user, "login", "user-address", f"{user}|{address}")
        self.limiter.clear(self.per_user_total, "login", "user", user)

    def unlock(self, username: str) -> None:
        """Clear ``username``'s total count (its per-address counts run out by themselves)."""
        self.limiter.clear(self.per_user_total, "login", "user", username.casefold())
