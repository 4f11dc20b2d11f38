"""Passwords, operator tokens and participant links.

Passwords are stored as argon2id hashes (argon2-cffi's defaults: 64 MiB, 3 passes); a hash of
an older scheme (scrypt) or older parameters is still accepted and replaced at the next sign-in.
Checking a password costs the same whether the operator exists or not. Operator tokens and participant
links are HMAC-SHA256 signed with the server's secret key (from ``COMANIP_SECRET_KEY``, or
generated once and kept in ``<data_dir>/secret_key`` with mode 0600). A participant link carries
only the participant's id, a purpose and the link's version, so it reaches that participant's own
pages and nothing else, until the session ends or an operator issues a new link (which revokes
the old); operator tokens expire, and signing out revokes all of that operator's tokens.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import os
import secrets
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

HASHER = PasswordHasher()  # argon2id
_NOBODY = HASHER.hash(secrets.token_urlsafe(16))  # what an unknown username is checked against


def hash_password(password: str) -> str:
    return HASHER.hash(password)


def check_password(password: str, stored: str | None) -> tuple[bool, bool]:
    """``(matches, should_rehash)``. ``stored`` None (no such operator) does the same work
    against a hash no password matches, so a wrong username takes as long as a wrong password."""
    if stored is None or not stored.startswith("$argon2"):
        _argon2_matches(password, _NOBODY)  # the same work, whatever is stored
        if stored is not None and stored.startswith("scrypt$"):
            return _scrypt_matches(password, stored), True
        return False, False
    ok = _argon2_matches(password, stored)
    return ok, ok and HASHER.check_needs_rehash(stored)


def verify_password(password: str, stored: str) -> bool:
    return check_password(password, stored)[0]


def _argon2_matches(password: str, stored: str) -> bool:
    try:
        return HASHER.verify(stored, password)
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False


def _scrypt_matches(password: str, stored: str) -> bool:
    """A hash of the scheme before argon2id (``scrypt$n$r$p$salt$digest``)."""
    try:
        _scheme, n, r, p, salt, digest = stored.split("$")
        candidate = hashlib.scrypt(password.encode(), salt=bytes.fromhex(salt), dklen=32, n=int(n), r=int(r), p=int(p))
    except ValueError:
        return False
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
        """A sign-in's token; ``sid`` names this sign-in (signing out ends it alone)."""
        return self.sign(
            {
                "purpose": "operator",
                "sub": operator_id,
                "name": username,
                "ver": version,
                "exp": int(time.time() + lifetime_s),
                "sid": secrets.token_hex(8),
            }
        )

    def participant_link(self, participant_id: int, version: int = 0) -> str:
        return self.sign({"purpose": "participant", "sub": participant_id, "ver": version})


def bearer_token_valid(signer: Signer, headers: Mapping[str, str]) -> bool:
    """Whether ``headers`` carry an operator's Bearer token signed by ``signer`` (the E-STOP's
    own listener asks; no database)."""
    header = headers.get("authorization", "")
    payload = signer.unsign(header[7:].strip()) if header.lower().startswith("bearer ") else None
    return isinstance(payload, dict) and payload.get("purpose") == "operator" and isinstance(payload.get("sub"), int)
