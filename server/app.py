"""The FastAPI application: the study-protocol REST API and the console's pages.

On start (the lifespan hook): migrations are applied, the study definitions registered, trials
left running by a previous server marked aborted, an ``admin`` operator created if there is none,
and the control process started under the supervisor (in the background; ``GET /api/control``
says when it is up).
"""

from __future__ import annotations

import logging
import os
import secrets
import threading
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from importlib import resources
from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.exc import TimeoutError as SQLTimeoutError
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from control.errors import ConfigError
from server import __version__
from server.api.body_guard import BodyGuard
from server.api.routes import auth, live, pages, participant, protocol, studies
from server.core import datadir
from server.core.audithead import HEAD, AuditHead, head_key
from server.core.config import Settings, get_settings
from server.core.datadir import DataDirLock
from server.core.db import Database, DatabaseFileGone
from server.core.estop import EstopGate
from server.core.estop_journal import JOURNAL
from server.core.security import Signer, hash_password, load_secret_key
from server.core.sitelease import Lease
from server.core.throttle import SignInThrottle
from server.crud import audit
from server.crud import studies as study_crud
from server.crud.errors import ProtocolViolation
from server.crud.trials import TrialService
from server.estop_process import EstopProcess, EstopProcessError, ListenerConfig
from server.live import LiveHub
from server.models import Operator
from server.runner import NoRobot, SupervisedRunner, TrialOutcome, TrialRunner

log = logging.getLogger("comanip.server")
RunnerFactory = Callable[[Settings, Callable[[TrialOutcome], None]], TrialRunner]


def default_runner(settings: Settings, on_ended: Callable[[TrialOutcome], None]) -> TrialRunner:
    if settings.control == "none":
        return NoRobot()
    hardware = str(settings.hardware_config.resolve()) if settings.hardware_config else None
    return SupervisedRunner(
        on_ended,
        backend=settings.control,
        out_dir=settings.trials_dir.resolve(),
        realtime=settings.realtime,
        viser=settings.viser,
        viser_port=settings.viser_port,
        hardware_config=hardware,
        dry_run=settings.hardware_dry_run,
        lsl=settings.lsl,
    )


def ensure_admin(database: Database, settings: Settings) -> str | None:
    """Create the ``admin`` operator when there is no operator; returns a generated password."""
    with database.session() as db:
        if db.scalar(select(Operator).limit(1)) is not None:
            return None
        password = settings.admin_password or secrets.token_urlsafe(12)
        op = Operator(username="admin", password_hash=hash_password(password), token_version=0)
        db.add(op)
        db.flush()
        audit.record(db, "system", "operator.add", "operator", op.id, None, {"username": "admin"})
    if settings.admin_password:
        return None
    path = settings.data_dir / "admin_password"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(password + "\n")
    return password


class AnnounceChanges:
    """ASGI middleware: a write under ``/api`` that succeeded tells the live pages to re-read."""

    def __init__(self, app: ASGIApp, hub: LiveHub) -> None:
        self.app = app
        self.hub = hub

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] != "http"
            or scope["method"] in ("GET", "HEAD", "OPTIONS")
            or not scope["path"].startswith("/api/")
        ):
            await self.app(scope, receive, send)
            return
        status = 500

        async def capture(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        await self.app(scope, receive, capture)
        if status < 400:
            self.hub.changed(path=scope["path"])


API_DESCRIPTION = """The study-protocol server of comanip: participants, schedules, sessions, trials, surveys,
audit, export.

Sign in with `POST /api/auth/login` (`{"username", "password"}`) and send the `token` it answers
as `Authorization: Bearer <token>`; `server/client.py` (`ComanipClient`) does this for Python
scripts. Errors answer `{"detail": ...}`: 401 not signed in, 403 not allowed, 404 not found, 409
not allowed by the protocol's state now (the detail says what is), 422 a malformed request."""


def _api_docs(app: FastAPI) -> None:
    """``/docs`` (Swagger UI) and ``/redoc`` from assets on this machine (fastapi-offline's copies
    of Swagger UI and ReDoc), without web fonts."""
    from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html

    assets = resources.files("fastapi_offline").joinpath("static")
    app.mount("/static/api-docs", StaticFiles(directory=str(assets)), name="api-docs")

    @app.get("/docs", include_in_schema=False)
    def swagger() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url="/openapi.json",
            title="comanip API",
            oauth2_redirect_url="/docs/oauth2-redirect",
            swagger_js_url="/static/api-docs/swagger-ui-bundle.js",
            swagger_css_url="/static/api-docs/swagger-ui.css",
            swagger_favicon_url="/static/favicon.svg",
            # validatorUrl: Swagger UI would load a badge from validator.swagger.io for a spec not on localhost.
            swagger_ui_parameters={"persistAuthorization": True, "validatorUrl": None},
        )

    @app.get("/docs/oauth2-redirect", include_in_schema=False)
    def swagger_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    @app.get("/redoc", include_in_schema=False)
    def redoc() -> HTMLResponse:
        return get_redoc_html(
            openapi_url="/openapi.json",
            title="comanip API",
            redoc_js_url="/api-docs/redoc.js",
            redoc_favicon_url="/static/favicon.svg",
            with_google_fonts=False,
        )

    redoc_js: list[bytes] = []

    @app.get("/api-docs/redoc.js", include_in_schema=False)
    def redoc_bundle() -> Response:
        # ReDoc's bundle draws its "powered by" logo from cdn.redoc.ly: this copy draws ours.
        if not redoc_js:
            text = assets.joinpath("redoc.standalone.js").read_text(encoding="utf-8")
            redoc_js.append(text.replace("https://cdn.redoc.ly/redoc/logo-mini.svg", "/static/favicon.svg").encode())
        return Response(redoc_js[0], media_type="text/javascript", headers={"Cache-Control": "max-age=3600"})


AUDIT_FLUSH_AT_SHUTDOWN_S = 2.0  # how long a stopping server waits for E-STOP audit rows


def create_app(settings: Settings | None = None, runner_factory: RunnerFactory = default_runner) -> FastAPI:
    settings = settings or get_settings()
    hub = LiveHub()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        datadir.prepare(settings.data_dir)
        lock = DataDirLock(settings.data_dir)
        lock.acquire()  # before anything is read or written: a second server stops here
        datadir.restrict_sqlite(settings.resolved_database_url)
        database = Database(
            settings.resolved_database_url, pool_size=settings.db_pool_size, pool_timeout_s=settings.db_pool_timeout_s
        )
        secret = load_secret_key(settings.secret_key, settings.data_dir)
        audit.keep_head(
            database.engine, AuditHead(settings.data_dir / HEAD, head_key(secret))
        )  # the log's end, kept outside it
        lease = Lease(database, settings.site, settings.data_dir)
        try:
            lease.acquire()  # before anything of the site is recovered: a second server of it stops here
        except Exception:
            audit.keep_head(database.engine, None)
            database.engine.dispose()
            lock.release()
            raise
        with database.session() as db:
            study_crud.sync(db, settings.studies_dir)
        password = ensure_admin(database, settings)
        if password:
            # The password itself goes to the file only (readable by this account), never to a log.
            log.warning(
                "created operator 'admin'; its password is in %s (readable by you only)",
                settings.data_dir / "admin_password",
            )
        service = TrialService(database, NoRobot(), site=settings.site)
        service.attach_journal(settings.data_dir / JOURNAL)
        recovered = service.recover()
        latch = service.load_estop_latch()
        unaudited = service.reconcile_journal()
        if unaudited:
            log.warning(
                "%d E-STOP journal entries had no audit row (the database could not take them before the last stop): "
                "audited now",
                unaudited,
            )
        if latch["latched"]:
            log.warning(
                "an E-STOP is latched (%s by %s: %s): no trial starts until an operator resets it",
                latch["at"],
                latch["by"],
                latch["reason"],
            )
        if recovered:
            log.warning("marked %d trial(s) left running by the previous server as aborted", recovered)

        def ended(outcome: TrialOutcome) -> None:
            service.on_ended(outcome)
            hub.changed(trial_key=outcome.trial_key)

        service.runner = runner_factory(settings, ended)
        service.runner.subscribe(hub.on_control_event)
        app.state.settings = settings
        app.state.database = database
        app.state.signer = Signer(secret)
        app.state.trials = service
        app.state.control_error = None

        def start_control() -> None:
            try:
                service.runner.start()
            except Exception as exc:  # RunnerError, or the worker failing to start at all
                app.state.control_error = str(exc)
                log.error("the control process did not start: %s", exc)

        listener: EstopProcess | None = None
        if settings.estop_listener:

            def pressed(entry: dict[str, Any], error: str | None, via: str, written: bool) -> None:
                service.note_estop(entry, error, via, written=written)
                hub.changed()  # every open console shows the latch (as a write through the application does)

            listener = EstopProcess(
                ListenerConfig(
                    host=settings.host,
                    port=settings.estop_port,
                    networks=list(settings.estop_networks),
                    trusted_proxies=list(settings.trusted_proxies),
                    rate=settings.estop_rate,
                    rate_total=settings.estop_rate_total,
                    console_ports=[settings.port],
                    journal=str(settings.data_dir / JOURNAL),
                    site=settings.site,
                    secret_hex=secret.hex(),
                ),
                relay=service.send_estop,
                pressed=pressed,
            )
            service.runner.on_stop_line(listener.attach_worker)  # each control worker's own line
        # The control worker and the E-STOP listener start side by side.
        starter = threading.Thread(target=start_control, name="control-start", daemon=True)
        starter.start()
        if listener is not None:
            try:
                app.state.estop_url = listener.start()
            except EstopProcessError as exc:  # the console falls back to the application's route
                log.error(
                    "the E-STOP listener process did not start (the console presses the application's route): %s", exc
                )
                listener = None
            else:
                log.info(
                    "the E-STOP listener process serves %s (scheduling: %s)", app.state.estop_url, listener.scheduling
                )
        try:
            yield
        finally:
            starter.join(timeout=60.0)
            if listener is not None:
                listener.close()
            service.runner.shutdown()
            if service.audits is not None:
                service.audits.close(AUDIT_FLUSH_AT_SHUTDOWN_S)  # what the database still cannot take is in the journal
            lease.release()
            audit.keep_head(database.engine, None)
            database.engine.dispose()
            lock.release()

    app = FastAPI(
        title="comanip",
        version=__version__,
        lifespan=lifespan,
        description=API_DESCRIPTION,
        docs_url=None,  # served below from local assets: nothing a page loads comes from outside the machine
        redoc_url=None,
    )
    app.state.hub = hub
    app.state.estop_gate = EstopGate(
        settings.estop_networks, settings.trusted_proxies, settings.estop_rate, settings.estop_rate_total
    )
    app.state.estop_url = None
    app.state.sign_in_throttle = SignInThrottle(
        settings.login_rate_per_user, settings.login_rate_per_address, settings.login_rate_per_user_total
    )
    app.add_middleware(AnnounceChanges, hub=hub)
    app.add_middleware(BodyGuard)  # outermost: nothing reads a body it has not bounded

    @app.exception_handler(ProtocolViolation)
    async def _protocol(request: Request, exc: ProtocolViolation) -> JSONResponse:
        return JSONResponse({"detail": str(exc), **exc.detail}, status_code=exc.status)

    @app.exception_handler(ConfigError)
    async def _config(request: Request, exc: ConfigError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=422)

    @app.exception_handler(SQLTimeoutError)
    async def _pool(request: Request, exc: SQLTimeoutError) -> JSONResponse:
        return JSONResponse(
            {"detail": "the server is busy (no database connection free); retry"},
            status_code=503,
            headers={"Retry-After": "1"},
        )

    @app.exception_handler(DatabaseFileGone)
    async def _file_gone(request: Request, exc: DatabaseFileGone) -> JSONResponse:
        log.error("%s", exc)
        return JSONResponse({"detail": str(exc)}, status_code=503)

    @app.exception_handler(OperationalError)
    async def _operational(request: Request, exc: OperationalError) -> JSONResponse:
        log.error("database error on %s %s: %s", request.method, request.url.path, exc.orig)
        return JSONResponse(
            {"detail": "the database is busy or unreachable; retry"}, status_code=503, headers={"Retry-After": "1"}
        )

    @app.exception_handler(IntegrityError)
    async def _integrity(request: Request, exc: IntegrityError) -> JSONResponse:
        return JSONResponse(
            {"detail": "the request conflicts with what is stored (a concurrent change); retry"}, status_code=409
        )

    @app.get("/api/health", tags=["meta"])
    def health() -> dict[str, Any]:
        return {"status": "ok", "version": __version__}

    for module in (auth, studies, protocol, participant, live, pages):
        app.include_router(module.router)
    _api_docs(app)
    app.mount("/static", StaticFiles(directory=str(resources.files("web").joinpath("static"))), name="static")
    return app
