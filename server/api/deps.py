"""Dependencies of the routes, as ``Annotated`` aliases: the database session, the signed-in
operator, the participant a link belongs to, the trial service."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request, status
from sqlalchemy.orm import Session as DBSession

from server.core.config import Settings
from server.core.db import Database
from server.core.security import Signer
from server.crud.trials import TrialService
from server.models import Operator, Participant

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


def get_operator(request: Request, db: DB) -> OperatorIdentity:
    signer: Signer = request.app.state.signer
    token = None
    header = request.headers.get("authorization", "")
    if header.lower().startswith("bearer "):
        token = header[7:].strip()
    token = token or request.cookies.get(COOKIE)
    payload = signer.unsign(token) if token else None
    if payload is None or payload.get("purpose") != "operator" or not isinstance(payload.get("sub"), int):
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "sign in as an operator (POST /api/auth/login)", headers={"WWW-Authenticate": "Bearer"})
    op = db.get(Operator, payload["sub"])
    if op is None or payload.get("ver") != op.token_version:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "this sign-in has ended; sign in again", headers={"WWW-Authenticate": "Bearer"})
    return OperatorIdentity(op.id, op.username)


CurrentOperator = Annotated[OperatorIdentity, Depends(get_operator)]


def get_link_participant(request: Request, db: DB, token: Annotated[str, Path(max_length=400)]) -> Participant:
    signer: Signer = request.app.state.signer
    payload = signer.unsign(token)
    if payload is None or payload.get("purpose") != "participant" or not isinstance(payload.get("sub"), int):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "this participant link is not valid")
    p = db.get(Participant, payload["sub"])
    if p is None:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "this participant link is not valid")
    return p


LinkParticipant = Annotated[Participant, Depends(get_link_participant)]


def get_trials(request: Request) -> TrialService:
    return request.app.state.trials


Trials = Annotated[TrialService, Depends(get_trials)]


def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


AppSettings = Annotated[Settings, Depends(get_settings_dep)]
