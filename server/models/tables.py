"""The protocol's tables. Personal data (demographics, consent) lives apart from trial data;
participants are known by pseudonymous codes only. Schedules, survey responses and the audit log
are immutable:
an update or delete raises."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, ClassVar

from sqlalchemy import JSON, DateTime, ForeignKey, Index, Integer, String, UniqueConstraint, event, text
from sqlalchemy.orm import DeclarativeBase, Mapped, Mapper, mapped_column, relationship


def utcnow() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    type_annotation_map: ClassVar[dict[Any, Any]] = {dict[str, Any]: JSON, list[Any]: JSON}


class Study(Base):
    __tablename__ = "studies"
    id: Mapped[int] = mapped_column(primary_key=True)
    key: Mapped[str] = mapped_column(String(64), unique=True)
    name: Mapped[str] = mapped_column(String(200))
    kind: Mapped[str] = mapped_column(String(8))
    seed: Mapped[int] = mapped_column(Integer)
    definition: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    participants: Mapped[list[Participant]] = relationship(back_populates="study")


class Dyad(Base):
    __tablename__ = "dyads"
    __table_args__ = (UniqueConstraint("study_id", "code"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"))
    code: Mapped[str] = mapped_column(String(32))
    enrolment_index: Mapped[int] = mapped_column(Integer)


class Participant(Base):
    __tablename__ = "participants"
    __table_args__ = (UniqueConstraint("study_id", "code"), UniqueConstraint("study_id", "enrolment_index", "member"))
    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"))
    code: Mapped[str] = mapped_column(String(32))
    enrolment_index: Mapped[int] = mapped_column(Integer)
    member: Mapped[int] = mapped_column(Integer, default=0)  # 0 alone; 1 or 2 in a dyad
    dyad_id: Mapped[int | None] = mapped_column(ForeignKey("dyads.id"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    link_version: Mapped[int] = mapped_column(
        Integer, default=0, server_default="0"
    )  # a revoked link names an older one
    study: Mapped[Study] = relationship(back_populates="participants")


class Demographics(Base):
    """Personal data, kept apart from trial data (and out of exports unless asked)."""

    __tablename__ = "demographics"
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), primary_key=True)
    age: Mapped[int] = mapped_column(Integer)
    gender: Mapped[str] = mapped_column(String(32))
    handedness: Mapped[str] = mapped_column(String(16))
    field_of_study: Mapped[str] = mapped_column(String(100))
    robot_familiarity: Mapped[int] = mapped_column(Integer)


class Consent(Base):
    __tablename__ = "consents"
    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), unique=True)
    version: Mapped[str] = mapped_column(String(32))
    given_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Schedule(Base):
    """Generated once at enrolment; immutable afterwards."""

    __tablename__ = "schedules"
    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), unique=True)
    version: Mapped[int] = mapped_column(Integer)
    content: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Session(Base):
    __tablename__ = "sessions"
    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), unique=True)
    state: Mapped[str] = mapped_column(String(32), default="consent")
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow, onupdate=utcnow)


class TrialAttempt(Base):
    """One attempt at one scheduled trial; repeats are new rows, nothing is deleted.

    There is one robot per site (``Settings.site``): the partial unique index lets at most one
    attempt be ``running`` per site, whatever races the requests run, and sites sharing a
    database run theirs side by side.
    """

    __tablename__ = "trial_attempts"
    __table_args__ = (
        UniqueConstraint("session_id", "schedule_index", "attempt"),
        Index(
            "one_running_trial_per_site",
            "site",
            unique=True,
            sqlite_where=text("state = 'running'"),
            postgresql_where=text("state = 'running'"),
        ),
    )
    id: Mapped[int] = mapped_column(primary_key=True)
    site: Mapped[str] = mapped_column(String(32), default="main", server_default="main")
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"))
    schedule_index: Mapped[int] = mapped_column(Integer)
    attempt: Mapped[int] = mapped_column(Integer, default=1)
    trial_key: Mapped[str] = mapped_column(String(128), unique=True)
    spec: Mapped[dict[str, Any]] = mapped_column(JSON)
    state: Mapped[str] = mapped_column(String(16), default="running")
    trial_file: Mapped[str | None] = mapped_column(String(500), nullable=True)
    checksum: Mapped[str | None] = mapped_column(String(64), nullable=True)
    outcome: Mapped[str | None] = mapped_column(String(16), nullable=True)
    reason: Mapped[str | None] = mapped_column(String(500), nullable=True)
    metrics: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    ended_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class TrialExclusion(Base):
    """An operator's decision to leave a scheduled trial out, with the reason: the block goes on
    without it, and results and reports count it. Immutable (a decision on record)."""

    __tablename__ = "trial_exclusions"
    __table_args__ = (UniqueConstraint("session_id", "schedule_index"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"))
    schedule_index: Mapped[int] = mapped_column(Integer)
    reason: Mapped[str] = mapped_column(String(500))
    actor: Mapped[str] = mapped_column(String(64))
    at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class SurveyResponse(Base):
    """One completed questionnaire; accepted once per (session, survey number)."""

    __tablename__ = "survey_responses"
    __table_args__ = (UniqueConstraint("session_id", "survey_index"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"))
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"))
    survey_index: Mapped[int] = mapped_column(Integer)
    instrument: Mapped[str] = mapped_column(String(64))
    label: Mapped[str | None] = mapped_column(String(8), nullable=True)
    answers: Mapped[dict[str, Any]] = mapped_column(JSON)
    scores: Mapped[dict[str, Any]] = mapped_column(JSON)
    submitted_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class AuditEntry(Base):
    """Append-only: who did what, when, with the state before and after; each row hash-chained to
    the one before (:mod:`server.core.auditchain`), and the database refuses to change or remove
    rows (triggers, migration 0003)."""

    __tablename__ = "audit_log"
    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    actor: Mapped[str] = mapped_column(String(64))
    action: Mapped[str] = mapped_column(String(64))
    entity: Mapped[str] = mapped_column(String(32))
    entity_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    before: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    after: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    hash: Mapped[str] = mapped_column(String(64))


class Operator(Base):
    __tablename__ = "operators"
    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    password_hash: Mapped[str] = mapped_column(String(200))
    token_version: Mapped[int] = mapped_column(Integer, default=0)  # signing out revokes every older token


class EndedSignIn(Base):
    """A sign-in that was signed out (its token's ``sid``): that token stops working, the
    operator's other sign-ins (another browser, a script) do not."""

    __tablename__ = "ended_sign_ins"
    id: Mapped[int] = mapped_column(primary_key=True)
    sid: Mapped[str] = mapped_column(String(32), unique=True)
    operator_id: Mapped[int] = mapped_column(ForeignKey("operators.id"))
    expires_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


class SiteLease(Base):
    """Which server runs a site's trials on a shared database (:mod:`server.core.sitelease`)."""

    __tablename__ = "site_leases"
    site: Mapped[str] = mapped_column(String(32), primary_key=True)
    holder: Mapped[str] = mapped_column(String(64))
    host: Mapped[str] = mapped_column(String(255))
    pid: Mapped[int] = mapped_column(Integer)
    data_dir: Mapped[str] = mapped_column(String(1024))
    renewed_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


class ImmutableRowError(RuntimeError):
    pass


def _forbid(mapper: Mapper[Any], connection: Any, target: Any) -> None:
    raise ImmutableRowError(f"{type(target).__name__} rows are immutable")


for _model in (Schedule, AuditEntry, SurveyResponse, TrialExclusion):
    event.listen(_model, "before_update", _forbid)
    event.listen(_model, "before_delete", _forbid)
