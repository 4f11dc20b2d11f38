"""What the E-STOP route needs before it may stop the robot: the caller, its reason, its limit.

The E-STOP accepts anything: no body, any content type, JSON with ``NaN`` or a number for a
reason, a reason of any length (kept to :data:`MAX_REASON` characters), invalid UTF-8 or lone
surrogates (replaced). Whatever it is sent, it stops. Who may press it without signing in is a
setting (``estop_networks``: loopback and the private networks a lab's console and tablets sit
on, by default); a signed-in operator may press it from anywhere. The caller is the TCP peer,
unless that peer is one of the ``trusted_proxies``, whose ``X-Forwarded-For`` is then read (the
address just before the first trusted hop). Each caller may press it ``estop_rate`` times (for
example ``10/second``); past that the robot is still told to stop (the message is small and
stopping twice is stopping), but the press is answered 429 and not audited again (a flood must
not fill the audit log); all callers together may press it ``estop_rate_total`` times. A press
from a browser page (an ``Origin`` header) stops only from this server's own console
(:func:`origin_allowed`).
"""

from __future__ import annotations

import ipaddress
import json
import time
from collections.abc import AsyncIterator, Sequence
from urllib.parse import parse_qs, urlsplit

from limits import parse as parse_rate
from limits.storage import MemoryStorage
from limits.strategies import MovingWindowRateLimiter

from server.core.text import fit

MAX_REASON = 500
MAX_BODY = 64 * 1024  # what is read of a body; the rest is not needed to stop
DEFAULT_REASON = "operator"

Network = ipaddress.IPv4Network | ipaddress.IPv6Network


def networks(specs: Sequence[str]) -> list[Network]:
    """Parse CIDR blocks (``ValueError`` names the bad one)."""
    out: list[Network] = []
    for spec in specs:
        try:
            out.append(ipaddress.ip_network(spec.strip(), strict=False))
        except ValueError:
            raise ValueError(f"not an address or network: {spec!r}") from None
    return out


def _address(text: str | None) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    try:
        return ipaddress.ip_address((text or "").strip().strip("[]"))
    except ValueError:
        return None


def within(address: str | None, blocks: Sequence[Network]) -> bool:
    ip = _address(address)
    if ip is None:
        return False
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return any(ip in block for block in blocks)


def caller_address(peer: str | None, forwarded_for: str | None, trusted: Sequence[Network]) -> str:
    """The caller: the TCP peer, or, when the peer is a trusted proxy, the last address in
    ``X-Forwarded-For`` that is not itself a trusted proxy. Never a header from anyone else."""
    address = peer or "unknown"
    if not forwarded_for or not within(address, trusted):
        return address
    for hop in reversed([h.strip() for h in forwarded_for.split(",") if h.strip()]):
        if _address(hop) is None:
            return address  # a malformed chain: believe only the proxy itself
        if not within(hop, trusted):
            return hop
    return address


def clean(text: str) -> str:
    """Printable text of at most :data:`MAX_REASON` characters: NUL and other control characters
    (but newlines and tabs) dropped, lone surrogates replaced."""
    text = text.encode("utf-8", "replace").decode("utf-8", "replace")
    text = "".join(c for c in text if c in "\n\t" or c.isprintable()).strip()
    return fit(text, MAX_REASON)


def reason_of(body: bytes, content_type: str | None) -> str:
    """The reason in whatever the button, a script or a foot pedal sent."""
    text = body[:MAX_BODY].decode("utf-8", "replace")
    kind = (content_type or "").split(";")[0].strip().lower()
    reason: object = None
    if kind == "application/x-www-form-urlencoded":
        values = parse_qs(text).get("reason")
        reason = values[0] if values else None
    else:
        try:
            data = json.loads(text)  # Python's reader takes NaN and Infinity
        except ValueError:
            data = text
        reason = data.get("reason") if isinstance(data, dict) else data
    if reason is None:
        return DEFAULT_REASON
    if not isinstance(reason, str):
        reason = json.dumps(reason, default=str)
    return clean(reason) or DEFAULT_REASON


async def read_some(chunks: AsyncIterator[bytes], limit: int = MAX_BODY) -> bytes:
    """The first ``limit`` bytes of a request body (an E-STOP never waits for 100 MB)."""
    out = bytearray()
    async for chunk in chunks:
        out += chunk
        if len(out) >= limit:
            break
    return bytes(out[:limit])


def origin_allowed(origin: str | None, host_header: str | None, console_ports: Sequence[int]) -> bool:
    """Whether a press carrying ``Origin`` may stop the robot: none (a hardware button, a script,
    a foot pedal) or a page of this server's own console: the same host name as this request's
    ``Host`` and one of the console's ports. Any other page the lab's browser shows is refused
    (a ``no-cors`` fetch or a ``text/plain`` form from another origin would otherwise latch it)."""
    if origin is None:
        return True
    parsed = urlsplit(origin.strip())
    if parsed.scheme not in ("http", "https") or not parsed.hostname or not host_header:
        return False
    try:
        port = parsed.port or (443 if parsed.scheme == "https" else 80)
        host = urlsplit("//" + host_header.strip()).hostname
    except ValueError:
        return False
    return host is not None and parsed.hostname.lower() == host.lower() and port in console_ports


class EstopGate:
    """Who may press E-STOP without signing in, from which pages, and how often: each caller
    ``rate``, and all callers together ``total_rate`` (presses past either still stop the robot;
    they are answered 429 and neither latched nor audited again)."""

    def __init__(
        self, allowed: Sequence[str], trusted_proxies: Sequence[str], rate: str, total_rate: str = "20/second"
    ) -> None:
        self.allowed = networks(allowed)
        self.trusted = networks(trusted_proxies)
        self.rate = parse_rate(rate)
        self.total_rate = parse_rate(total_rate)
        self.limiter = MovingWindowRateLimiter(MemoryStorage())

    def caller(self, peer: str | None, forwarded_for: str | None) -> str:
        return caller_address(peer, forwarded_for, self.trusted)

    def may_press(self, caller: str, signed_in: bool) -> bool:
        return signed_in or within(caller, self.allowed)

    def take(self, caller: str) -> bool:
        """Count one press; False when the caller, or all callers together, are over their rate."""
        return bool(self.limiter.hit(self.rate, "estop", caller)) and bool(
            self.limiter.hit(self.total_rate, "estop-total")
        )

    def retry_after_s(self, caller: str) -> int:
        reset = max(
            self.limiter.get_window_stats(self.rate, "estop", caller)[0],
            self.limiter.get_window_stats(self.total_rate, "estop-total")[0],
        )
        return max(1, int(reset - time.time()) + 1)
