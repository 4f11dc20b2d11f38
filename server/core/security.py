"""Passwords, operator tokens and participant links.

Passwords are stored as scrypt hashes with a per-password salt. Operator tokens and participant
links are HMAC-SHA256 signed with the server's secret key (from ``COMANIP_SECRET_KEY``, or
generated once and kept in ``<data_dir>/secret_key`` with mode 0600). A participant link carries
only the participant's id and a purpose, so it reaches that participant's own pages and nothing
else; operator tokens expire, and signing out revokes all of that operator's tokens.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import os
import secrets
import time
from pathlib import Path
from typing import Any

SCRYPT = {"n": 2**14, "r": 8, "p": 1}


def hash_password(password: str) -> str:
    salt = secrets.token_bytes(16)
    digest = hashlib.scrypt(password.encode(), salt=salt, dklen=32, **SCRYPT)
    return "scrypt${n}${r}${p}${salt}${digest}".format(**SCRYPT, salt=salt.hex(), digest=digest.hex())


def verify_password(password: str, stored: str) -> bool:
    try:
        scheme, n, r, p, salt, digest = stored.split("$")
    except ValueError:
        return False
    if scheme != "scrypt":
        return False
    candidate = hashlib.scrypt(password.encode(), salt=bytes.fromhex(salt), dklen=32, n=int(n), r=int(r), p=int(p))
    return hmac.compare_digest(candidate.hex(), digest)


def load_secret_key(configured: str | None, data_dir: Path) -> bytes:
    if configured:
        return configured.encode()
    path = data_dir / "secret_key"
    if path.exists():
        return path.read_bytes().strip()
    data_dir.mkdir(parents=True, exist_ok=True)
    key = secrets.token_hex(32).encode()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key)
    return key


def _b64(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).rstrip(b"=").decode()


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


class Signer:
    """Signs small JSON payloads: ``<payload>.<signature>``, both base64url."""

    def __init__(self, key: bytes) -> None:
        self.key = key

    def _sig(self, body: str) -> str:
        return _b64(hmac.new(self.key, body.encode(), hashlib.sha256).digest())

    def sign(self, payload: dict[str, Any]) -> str:
        body = _b64(json.dumps(payload, separators=(",", ":"), sort_keys=True).encode())
        return f"{body}.{self._sig(body)}"

    def unsign(self, token: str) -> dict[str, Any] | None:
        """The payload, or None for a forged, malformed or expired token."""
        if not token.isascii():
            return None
        body, _, sig = token.partition(".")
        if not body or not sig or not hmac.compare_digest(sig.encode(), self._sig(body).encode()):
            return None
        try:
            payload = json.loads(_unb64(body))
        except (ValueError, UnicodeDecodeError):
            return None
        if not isinstance(payload, dict):
            return None
        expires = payload.get("exp")
        if expires is not None and (not isinstance(expires, (int, float)) or expires < time.time()):
            return None
        return payload

    def operator_token(self, operator_id: int, username: str, version: int, lifetime_s: float) -> str:
        return self.sign({"purpose": "operator", "sub": operator_id, "name": username, "ver": version, "exp": int(time.time() + lifetime_s)})

    def participant_link(self, participant_id: int) -> str:
        return self.sign({"purpose": "participant", "sub": participant_id})
