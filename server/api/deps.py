"""Dependencies of the routes, as ``Annotated`` aliases: the database session, the signed-in
operator, the participant a link belongs to, the trial service."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated
from urllib.parse import urlsplit

from fastapi import Depends, HTTPException, Path, Request, Security, status
from fastapi.security import APIKeyCookie, HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import select
from sqlalchemy.orm import Session as DBSession

from server.core.config import Settings
from server.core.db import Database
from server.core.estop import within
from server.core.security import Signer
from server.crud import participants as parts
from server.crud.trials import TrialService
from server.models import EndedSignIn, Operator, Participant

LINK_ENDS_AT = ("complete",)  # the session states in which a participant's link no longer opens

COOKIE = "comanip_session"
Id = Annotated[int, Path(ge=1, le=2_147_483_647)]


def get_db(request: Request) -> Iterator[DBSession]:
    """A session per request; routes that write commit before they answer, so a 2xx means stored."""
    database: Database = request.app.state.database
    with database.factory() as db:
        yield db


DB = Annotated[DBSession, Depends(get_db)]


@dataclass(frozen=True)
class OperatorIdentity:
    id: int
    username: str
    sid: str | None = None  # this sign-in (None for tokens from before sign-ins were named)
    expires: int = 0  # when its token expires (Unix time)


SAFE_METHODS = ("GET", "HEAD", "OPTIONS")


def over_tls(request: Request) -> bool:
    """Whether the browser reached this server over TLS (directly, or through a trusted proxy
    that says so in ``X-Forwarded-Proto``): then the sign-in cookie is ``Secure``."""
    if request.url.scheme == "https":
        return True
    gate = request.app.state.estop_gate
    peer = request.client.host if request.client else None
    return within(peer, gate.trusted) and request.headers.get("x-forwarded-proto", "").lower() == "https"


def same_origin(request: Request) -> bool:
    """A cookie-authenticated write must come from this server's own pages: its ``Origin`` (or,
    without one, its ``Referer``) is this server's scheme, host and port. ``SameSite=Strict``
    does not cover a page on another port of the same host, which browsers count as same-site."""
    origin = request.headers.get("origin") or request.headers.get("referer")
    if not origin:
        return False
    parsed = urlsplit(origin)
    own = urlsplit(str(request.base_url))
    scheme = "https" if over_tls(request) else own.scheme
    return (parsed.scheme, parsed.netloc.lower()) in {(scheme, own.netloc.lower()), (own.scheme, own.netloc.lower())}


def _operator_payload(request: Request) -> dict[str, object] | None:
    signer: Signer = request.app.state.signer
    token = None
    header = request.headers.get("authorization", "")
    if header.lower().startswith("bearer "):
        token = header[7:].strip()
    elif request.cookies.get(COOKIE):
        token = request.cookies.get(COOKIE)
        if request.method not in SAFE_METHODS and not same_origin(request):
            raise HTTPException(
                status.HTTP_403_FORBIDDEN,
                "a write signed in by cookie must come from this server's own pages (Origin); scripts use the Bearer "
                "token",
            )
    payload = signer.unsign(token) if token else None
    return payload if isinstance(payload, dict) else None


def operator_token_valid(request: Request) -> bool:
    """Whether the request carries an operator's token signed by this server (no database: the
    E-STOP asks it, and must not wait for one)."""
    try:
        payload = _operator_payload(request)
    except HTTPException:
        return False
    return payload is not None and payload.get("purpose") == "operator" and isinstance(payload.get("sub"), int)


# How an operator signs in, as the OpenAPI says it: a script sends the token that POST
# /api/auth/login answers as a Bearer token; the console's pages carry it in a cookie. (Both are
# read by get_operator itself; these only describe them.)
BEARER = HTTPBearer(
    auto_error=False,
    scheme_name="bearer",
    description="the `token` of POST /api/auth/login, as `Authorization: Bearer <token>`",
)
SESSION_COOKIE = APIKeyCookie(
    name=COOKIE,
    auto_error=False,
    scheme_name="console-cookie",
    description="the console's sign-in cookie (writes need this server's Origin)",
)


def get_operator(
    request: Request,
    _bearer: Annotated[HTTPAuthorizationCredentials | None, Security(BEARER)] = None,
    _cookie: Annotated[str | None, Security(SESSION_COOKIE)] = None,
) -> OperatorIdentity:
    """The signed-in operator, read in a session of its own that is closed before the route runs
    (a request waiting for, e.g., the trial-start lock must not hold a pooled connection)."""
    payload = _operator_payload(request)
    if payload is None or payload.get("purpose") != "operator" or not isinstance(payload.get("sub"), int):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "sign in as an operator (POST /api/auth/login)",
            headers={"WWW-Authenticate": "Bearer"},
        )
    database: Database = request.app.state.database
    sid = payload.get("sid")
    with database.session() as db:
        op = db.get(Operator, payload["sub"])
        ended = isinstance(sid, str) and db.scalar(select(EndedSignIn.id).where(EndedSignIn.sid == sid)) is not None
        if op is None or payload.get("ver") != op.token_version or ended:
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                "this sign-in has ended; sign in again",
                headers={"WWW-Authenticate": "Bearer"},
            )
        exp = payload.get("exp")
        return OperatorIdentity(
            op.id, op.username, sid if isinstance(sid, str) else None, exp if isinstance(exp, int) else 0
        )


CurrentOperator = Annotated[OperatorIdentity, Depends(get_operator)]


def get_link_participant(request: Request, db: DB, token: Annotated[str, Path(max_length=400)]) -> Participant:
    return check_link(request.app.state.signer, db, token)


def check_link(signer: Signer, db: DBSession, token: str) -> Participant:
    """The participant of a valid, current link (403 otherwise)."""
    payload = signer.unsign(token)
    if payload is None or payload.get("purpose") != "participant" or not isinstance(payload.get("sub"), int):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "this participant link is not valid")
    p = db.get(Participant, payload["sub"])
    if p is None:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "this participant link is not valid")
    if payload.get("ver", 0) != p.link_version:
        raise HTTPException(
            status.HTTP_403_FORBIDDEN, "this participant link was replaced by a newer one; ask the experimenter for it"
        )
    if parts.session_of(db, p).state in LINK_ENDS_AT:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "this participant link has expired: the session has ended")
    return p


LinkParticipant = Annotated[Participant, Depends(get_link_participant)]


def get_trials(request: Request) -> TrialService:
    return request.app.state.trials


Trials = Annotated[TrialService, Depends(get_trials)]


def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


AppSettings = Annotated[Settings, Depends(get_settings_dep)]
