"""SQLAlchemy 2.0 typed models of the study protocol."""

from server.models.tables import (
    AuditEntry,
    Base,
    Consent,
    Demographics,
    Dyad,
    EndedSignIn,
    Operator,
    Participant,
    Schedule,
    Session,
    SiteLease,
    Study,
    SurveyResponse,
    TrialAttempt,
    TrialExclusion,
)

__all__ = [
    "AuditEntry",
    "Base",
    "Consent",
    "Demographics",
    "Dyad",
    "EndedSignIn",
    "Operator",
    "Participant",
    "Schedule",
    "Session",
    "SiteLease",
    "Study",
    "SurveyResponse",
    "TrialAttempt",
    "TrialExclusion",
]
