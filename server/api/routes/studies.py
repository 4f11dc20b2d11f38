"""Studies, enrolment, export and the audit log."""

from __future__ import annotations

import io
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Path, Query, Request
from fastapi.responses import FileResponse, Response
from sqlalchemy import select

from server.api.deps import DB, CurrentOperator
from server.core.times import utc_iso
from server.crud import audit, export, results, studies
from server.crud import participants as parts
from server.models import Study
from server.schemas import OPERATOR_ERRORS, AuditRow, Balance, EnrolIn, Enrolment, Results, StudyInfo

router = APIRouter(prefix="/api", tags=["studies"], responses=OPERATOR_ERRORS)
StudyKey = Annotated[str, Path(pattern=r"^[A-Za-z0-9_-]{1,64}$")]


@router.get("/studies", responses={200: {"model": list[StudyInfo], "description": "the registered studies"}})
def list_studies(operator: CurrentOperator, db: DB) -> list[dict[str, Any]]:
    return [studies.summary(db, row) for row in db.scalars(select(Study).order_by(Study.key))]


@router.get("/studies/{key}", responses={200: {"model": StudyInfo, "description": "the study"}})
def get_study(key: StudyKey, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    return studies.summary(db, studies.get(db, key))


@router.post(
    "/studies/{key}/participants",
    status_code=201,
    responses={
        201: {
            "model": Enrolment,
            "description": "the new participant (a dyad: its first member, with `dyad`) and their session",
        }
    },
)
def enrol(key: StudyKey, operator: CurrentOperator, db: DB, body: EnrolIn | None = None) -> dict[str, Any]:
    p = parts.enrol(
        db,
        studies.get(db, key),
        operator.username,
        index=body.enrolment_index if body is not None else None,
        code=body.code if body is not None else None,
    )
    db.commit()
    return parts.view(db, p)


@router.get(
    "/studies/{key}/participants",
    responses={200: {"model": list[Enrolment], "description": "the study's participants (a dyad by its first member)"}},
)
def list_participants(key: StudyKey, operator: CurrentOperator, db: DB) -> list[dict[str, Any]]:
    return parts.views(db, studies.get(db, key))


@router.get("/studies/{key}/balance", responses={200: {"model": Balance, "description": "the counterbalancing cells"}})
def balance(key: StudyKey, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    """Enrolled sessions per counterbalancing cell, and the spread between the fullest and emptiest."""
    return results.balance(db, studies.get(db, key))


@router.get(
    "/studies/{key}/results", responses={200: {"model": Results, "description": "the study's results and outcomes"}}
)
def study_results(key: StudyKey, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    """Analysed trials' metrics, per participant and per controller and task type (mean, std, n)."""
    return results.summary(db, studies.get(db, key))


@router.get("/studies/{key}/statistics")
def statistics(key: StudyKey, operator: CurrentOperator, db: DB, all_trials: bool = False) -> dict[str, Any]:
    """Every table of the analysis (avg_std, controllers vs humans, t-tests, correlations, surveys),
    with the per-trial rows they are computed from."""
    from server.analysis.study import analyse

    return analyse(db, studies.get(db, key), analysed_only=not all_trials)


@router.post("/studies/{key}/report")
def build_report(key: StudyKey, request: Request, operator: CurrentOperator, db: DB) -> dict[str, Any]:
    """Write the HTML report (tables and plots) into the data directory; read it from ``/report/index.html``."""
    from server.analysis.report import write_report
    from server.analysis.study import analyse

    study = studies.get(db, key)
    out = request.app.state.settings.data_dir / "reports" / key
    written = write_report(analyse(db, study), out, title=study.name)
    audit.record(db, operator.username, "report.build", "study", study.id, None, {"trials": written["trials"]})
    db.commit()
    return {
        **{k: v for k, v in written.items() if k not in ("out", "html")},
        "url": f"/api/studies/{key}/report/index.html",
    }


@router.get(
    "/studies/{key}/report/{name}",
    response_class=FileResponse,
    responses={
        200: {
            "description": "one file of the study's report, by its name's extension",
            "content": {
                "text/html": {},
                "image/png": {},
                "text/csv": {},
                "text/css": {},
                "application/json": {},
            },
        }
    },
)
def report_file(
    key: StudyKey,
    name: Annotated[str, Path(pattern=r"^[a-z0-9_-]{1,40}\.(html|png|csv|css|json)$")],
    request: Request,
    operator: CurrentOperator,
) -> FileResponse:
    path = request.app.state.settings.data_dir / "reports" / key / name
    if not path.is_file():
        raise HTTPException(
            404, f"no report file {name!r} for study {key!r}; build the report first (POST /api/studies/{key}/report)"
        )
    return FileResponse(path, headers={"Cache-Control": "no-store"})


@router.get(
    "/studies/{key}/export/{table}",
    response_model=None,
    responses={
        200: {
            "description": "the table's rows: JSON objects, or CSV with a header (their columns, units and "
            "meanings: the KEY_schema.json that comanip export writes beside the tables)",
            "content": {
                "application/json": {"schema": {"type": "array", "items": {"type": "object"}}},
                "text/csv": {"schema": {"type": "string"}},
            },
        }
    },
)
def export_table(
    key: StudyKey,
    table: Literal["participants", "trials", "metrics", "surveys", "audit"],
    request: Request,
    operator: CurrentOperator,
    db: DB,
    format: Literal["csv", "json"] = "json",
    personal: Annotated[bool, Query(description="include demographics and consent (personal data)")] = False,
) -> Response | list[dict[str, Any]]:
    study = studies.get(db, key)
    rows = export.table(db, study, table, personal=personal, data_dir=request.app.state.settings.data_dir)
    if personal:
        audit.record(db, operator.username, "export.personal", "study", study.id, None, {"table": table})
        db.commit()
    if format == "json":
        return rows
    buffer = io.StringIO()
    export.to_csv(rows, buffer, export.schema(table, personal=personal))
    return Response(
        buffer.getvalue(),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="{key}_{table}.csv"'},
    )


@router.get("/audit", responses={200: {"model": list[AuditRow], "description": "audit entries after `after_id`"}})
def audit_log(
    operator: CurrentOperator,
    db: DB,
    after_id: Annotated[int, Query(ge=0, le=2_147_483_647)] = 0,
    limit: Annotated[int, Query(ge=1, le=5000)] = 500,
    entity: Annotated[str | None, Query(pattern=r"^[a-z_]{1,32}$")] = None,
) -> list[dict[str, Any]]:
    return [
        {
            "id": e.id,
            "at": utc_iso(e.at),
            "actor": e.actor,
            "action": e.action,
            "entity": e.entity,
            "entity_id": e.entity_id,
            "before": e.before,
            "after": e.after,
        }
        for e in audit.entries(db, entity=entity, limit=limit, after_id=after_id)
    ]
