"""Operator sign-in: a signed, expiring token, as a bearer token or an HttpOnly cookie."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Path, Request, Response, status
from sqlalchemy import delete, select

from server.api.deps import COOKIE, DB, CurrentOperator, over_tls
from server.core.security import check_password, hash_password
from server.core.throttle import SignInThrottle
from server.crud import audit
from server.models import EndedSignIn, Operator
from server.schemas import LoginIn, OperatorIn, OperatorInfo, Problem, SignedOut, SignIn

router = APIRouter(
    prefix="/api/auth",
    tags=["auth"],
    responses={
        401: {"model": Problem, "description": "wrong username or password, or not signed in"},
        429: {"model": Problem, "description": "too many sign-in attempts; retry after `Retry-After` seconds"},
    },
)


@router.post(
    "/login",
    responses={
        200: {"model": SignIn, "description": "the token to send as `Authorization: Bearer <token>`"},
        429: {"description": "too many failed sign-ins for this username or from this address (Retry-After)"},
    },
)
def login(body: LoginIn, request: Request, response: Response, db: DB) -> dict[str, Any]:
    """Sign in. Attempts are throttled per username and address together, per address and per
    username (``COMANIP_LOGIN_RATE_PER_USER``, ``COMANIP_LOGIN_RATE_PER_ADDRESS``,
    ``COMANIP_LOGIN_RATE_PER_USER_TOTAL``), counted before the password is checked; a success
    clears its username's counts. The cookie is ``Secure`` when the server is reached over TLS."""
    throttle: SignInThrottle = request.app.state.sign_in_throttle
    address = request.app.state.estop_gate.caller(
        request.client.host if request.client else None, request.headers.get("x-forwarded-for")
    )
    wait = throttle.take(body.username, address)  # counted before the password is checked
    if wait is not None:
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            f"too many failed sign-ins; try again in {wait} s",
            headers={"Retry-After": str(wait)},
        )
    op = db.scalar(select(Operator).where(Operator.username == body.username))
    ok, rehash = check_password(body.password, op.password_hash if op else None)
    if op is None or not ok:
        throttle.failed(address)
        audit.record(
            db, body.username, "auth.login_failed", "operator", op.id if op else None, None, {"address": address}
        )
        db.commit()
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong username or password")
    throttle.succeeded(body.username, address)
    if rehash:
        op.password_hash = hash_password(body.password)
    lifetime = request.app.state.settings.token_lifetime_s
    token = request.app.state.signer.operator_token(op.id, op.username, op.token_version, lifetime)
    response.set_cookie(
        COOKIE, token, max_age=int(lifetime), httponly=True, samesite="strict", secure=over_tls(request)
    )
    db.execute(
        delete(EndedSignIn).where(EndedSignIn.expires_at < datetime.now(UTC))
    )  # their tokens have expired anyway
    audit.record(db, op.username, "auth.login", "operator", op.id)
    db.commit()
    return {"token": token, "username": op.username, "expires_in_s": lifetime}


@router.post("/logout", responses={200: {"model": SignedOut, "description": "signed out"}})
def logout(response: Response, operator: CurrentOperator, db: DB, everywhere: bool = False) -> dict[str, Any]:
    """Sign out: this sign-in's token stops working (the operator's other sign-ins, another
    browser or a script, go on). ``?everywhere=true``: every token the operator holds stops."""
    response.delete_cookie(COOKIE)
    if everywhere or operator.sid is None:
        op = db.get(Operator, operator.id)
        assert op is not None
        op.token_version += 1
    else:
        db.add(
            EndedSignIn(
                sid=operator.sid, operator_id=operator.id, expires_at=datetime.fromtimestamp(operator.expires, UTC)
            )
        )
    audit.record(
        db,
        operator.username,
        "auth.logout",
        "operator",
        operator.id,
        None,
        {"everywhere": everywhere or operator.sid is None},
    )
    db.commit()
    return {"signed_out": operator.username, "everywhere": everywhere or operator.sid is None}


@router.get("/me", responses={200: {"model": OperatorInfo, "description": "the signed-in operator"}})
def me(operator: CurrentOperator) -> dict[str, Any]:
    return {"id": operator.id, "username": operator.username}


@router.post("/operators", status_code=201, responses={201: {"model": OperatorInfo, "description": "the new operator"}})
def add_operator(body: OperatorIn, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    if db.scalar(select(Operator).where(Operator.username == body.username)) is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"operator {body.username!r} exists")
    op = Operator(username=body.username, password_hash=hash_password(body.password), token_version=0)
    db.add(op)
    db.flush()
    audit.record(db, operator.username, "operator.add", "operator", op.id, None, {"username": op.username})
    db.commit()
    return {"id": op.id, "username": op.username}


@router.post(
    "/operators/{username}/unlock",
    responses={
        200: {"model": OperatorInfo, "description": "the operator whose sign-in count was cleared"},
        404: {"model": Problem, "description": "no such operator"},
    },
)
def unlock_operator(
    username: Annotated[str, Path(max_length=64)], request: Request, operator: CurrentOperator, db: DB
) -> dict[str, Any]:
    """Clear another operator's count of sign-in attempts (someone else's bad tries locked them
    out); audited."""
    op = db.scalar(select(Operator).where(Operator.username == username))
    if op is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no operator {username!r}")
    request.app.state.sign_in_throttle.unlock(username)
    audit.record(db, operator.username, "operator.unlock", "operator", op.id, None, {"username": op.username})
    db.commit()
    return {"id": op.id, "username": op.username}
