"""Operator sign-in: a signed, expiring token, as a bearer token or an HttpOnly cookie."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request, Response, status
from sqlalchemy import select

from server.api.deps import COOKIE, DB, CurrentOperator
from server.core.security import hash_password, verify_password
from server.crud import audit
from server.models import Operator
from server.schemas import LoginIn, OperatorIn

router = APIRouter(prefix="/api/auth", tags=["auth"])


@router.post("/login")
def login(body: LoginIn, request: Request, response: Response, db: DB) -> dict[str, Any]:
    op = db.scalar(select(Operator).where(Operator.username == body.username))
    if op is None or not verify_password(body.password, op.password_hash):
        audit.record(db, body.username, "auth.login_failed", "operator", op.id if op else None)
        db.commit()
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong username or password")
    lifetime = request.app.state.settings.token_lifetime_s
    token = request.app.state.signer.operator_token(op.id, op.username, op.token_version, lifetime)
    response.set_cookie(COOKIE, token, max_age=int(lifetime), httponly=True, samesite="strict")
    audit.record(db, op.username, "auth.login", "operator", op.id)
    db.commit()
    return {"token": token, "username": op.username, "expires_in_s": lifetime}


@router.post("/logout")
def logout(response: Response, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    """Sign out everywhere: every token this operator holds stops working."""
    response.delete_cookie(COOKIE)
    op = db.get(Operator, operator.id)
    assert op is not None
    op.token_version += 1
    audit.record(db, operator.username, "auth.logout", "operator", operator.id)
    db.commit()
    return {"signed_out": operator.username}


@router.get("/me")
def me(operator: CurrentOperator) -> dict[str, Any]:
    return {"id": operator.id, "username": operator.username}


@router.post("/operators", status_code=201)
def add_operator(body: OperatorIn, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    if db.scalar(select(Operator).where(Operator.username == body.username)) is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"operator {body.username!r} exists")
    op = Operator(username=body.username, password_hash=hash_password(body.password), token_version=0)
    db.add(op)
    db.flush()
    audit.record(db, operator.username, "operator.add", "operator", op.id, None, {"username": op.username})
    db.commit()
    return {"id": op.id, "username": op.username}
