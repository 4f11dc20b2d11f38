"""Trial attempts: start through the control process, stop, invalidate, record the end.

One robot, one running trial: starts are serialised by a lock in this process and, across
processes, by the database's partial unique index on running attempts. An aborted or invalid
attempt stays on record; the scheduled trial is run again as the next attempt. Competency
training runs practice attempts, recorded with ``schedule_index`` -1 or -2 (the controller's
position in the competency order).
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError

from control.runtime.messages import MAX_RELEASED_PRESSES
from server.core.db import Database
from server.core.estop_journal import AuditQueue, EstopJournal
from server.core.text import fit as fit_text
from server.core.times import as_utc, utc_iso
from server.crud import audit
from server.crud import participants as parts
from server.crud import sessions as sess
from server.crud.errors import Conflict, Invalid, NotFound, Unavailable
from server.models import AuditEntry, Participant, Session, Study, TrialAttempt, TrialExclusion
from server.protocol.session import IllegalTransition, block_of_state, check_trial_transition
from server.protocol.studies import PRACTICE_DIRECTIONS
from server.runner import RunnerError, TrialOutcome, TrialRequest, TrialRunner

log = logging.getLogger(__name__)
RESET_AUDIT_WAIT_S = 5.0  # a reset waits this long for the presses' audit rows to be written
START_WAIT_S = 2.0  # how long a start waits for another start to finish
END_RETRY_S = 2.0  # how often a trial's end that could not be stored is tried again
REASON_CHARS = 500  # TrialAttempt.reason's column


def fit(text: str, limit: int = REASON_CHARS) -> str:
    """``text`` within TrialAttempt.reason's column (:func:`server.core.text.fit`)."""
    return fit_text(text, limit)


def paper_metrics(path: str | None) -> dict[str, Any]:
    """The paper's per-trial metrics of the recorded file (``not_computable`` says what is not)."""
    if not path:
        return {}
    from server.analysis.metrics import trial_metrics
    from server.analysis.series import AnalysisError, from_trial_file

    try:
        values = trial_metrics(from_trial_file(path))
    except AnalysisError as exc:
        return {"not_computable": {"all": str(exc)}}
    except Exception:  # never lose a trial's end over its analysis
        log.exception("the metrics of %s could not be computed", path)
        return {"not_computable": {"all": "the analysis failed; see the server log"}}
    values.pop("units", None)
    values.pop("task", None)
    values.pop("samples", None)
    return values


def trial_seed(study_seed: int, enrolment_index: int, schedule_index: int, attempt: int) -> int:
    return (study_seed * 1_000_003 + enrolment_index * 10_007 + (schedule_index + 3) * 101 + attempt) % (2**31 - 1)


class TrialService:
    """Trials of one site (``Settings.site``): the site's robot runs one trial at a time; sites that
    share a database start, stop, recover and latch their E-STOP each on their own."""

    def __init__(self, database: Database, runner: TrialRunner, site: str = "main") -> None:
        self.database = database
        self.runner = runner
        self.site = site
        self._start_lock = threading.Lock()
        self._latch: dict[str, Any] | None = None
        # The presses the E-STOP listener sent on the control worker's own line since the last
        # reset: the reset releases them there (the worker refuses starts while one is held).
        self._latched_presses: list[str] = []
        self._presses_lock = threading.Lock()
        self._pending: dict[str, tuple[TrialOutcome, str]] = {}
        self._pending_lock = threading.Lock()
        self._retrier: threading.Thread | None = None
        self.journal: EstopJournal | None = None
        self.audits: AuditQueue | None = None

    # -- start ------------------------------------------------------------------------------------
    def start(
        self,
        session_id: int,
        actor: str,
        *,
        schedule_index: int | None = None,
        task: str | None = None,
        direction: str | None = None,
        leader: str = "simulated",
        participant_model: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        latch = self.estop_state()
        if latch["latched"]:
            raise Conflict(
                f"E-STOP is latched (at {latch['at']} by {latch['by']}: {latch['reason']}); an operator must reset it, "
                "with a reason, before a trial starts",
                estop=latch,
            )
        if not self._start_lock.acquire(timeout=START_WAIT_S):  # one trial at a time: a concurrent start fails fast
            raise Conflict("another trial start is in progress")
        try:
            attempt_id, request = self._create(
                session_id, actor, schedule_index, task, direction, leader, participant_model
            )
            try:
                path = self.runner.run_trial(request)
            except RunnerError as exc:
                self._end(attempt_id, "aborted", f"the control process could not start it: {exc}", actor="system")
                if exc.held_presses:  # pressed as the start was on its way: the press won
                    self._note_held_presses(exc.held_presses, actor)
                    raise Conflict(str(exc), estop=self.estop_state()) from None
                raise Unavailable(str(exc)) from None
            with self.database.session() as db:
                a = db.get(TrialAttempt, attempt_id)
                assert a is not None
                if a.trial_file is None:
                    a.trial_file = path or None
                return sess.attempt_view(a)
        finally:
            self._start_lock.release()

    def _create(
        self,
        session_id: int,
        actor: str,
        schedule_index: int | None,
        task: str | None,
        direction: str | None,
        leader: str,
        participant_model: dict[str, Any] | None,
    ) -> tuple[int, TrialRequest]:
        with self.database.session() as db:
            session = sess.get(db, session_id, lock=True)
            running = db.scalar(
                select(TrialAttempt).where(TrialAttempt.state == "running", TrialAttempt.site == self.site)
            )
            if running is not None:
                raise Conflict(f"trial {running.trial_key} is running; stop it first", running=running.id)
            elsewhere = db.scalar(
                select(TrialAttempt).where(TrialAttempt.state == "running", TrialAttempt.session_id == session.id)
            )
            if elsewhere is not None:
                raise Conflict(
                    f"this session's trial {elsewhere.trial_key} is running at site {elsewhere.site!r}",
                    running=elsewhere.id,
                    site=elsewhere.site,
                )
            study = sess.study_of(db, session)
            lead = db.get(Participant, session.participant_id)
            assert lead is not None
            schedule = parts.schedule_of(db, session)
            spec = self._choose(db, session, study, schedule, schedule_index, task, direction)
            index = int(spec["index"])
            attempt = (
                db.scalar(
                    select(func.max(TrialAttempt.attempt)).where(
                        TrialAttempt.session_id == session.id, TrialAttempt.schedule_index == index
                    )
                )
                or 0
            ) + 1
            slot = f"t{index:02d}" if index >= 0 else f"practice{-index}"
            key = f"{study.key}-{lead.code}-{slot}-a{attempt}"
            spec = {**spec, "leader": leader}
            params = (
                _parameters(study.definition, spec.get("label")) if spec.get("follower", "robot") == "robot" else {}
            )
            if params:
                spec["controller_params"] = params  # in the attempt's record and audit, beside the controller
            row = TrialAttempt(
                site=self.site,
                session_id=session.id,
                schedule_index=index,
                attempt=attempt,
                trial_key=key,
                spec=spec,
                state="running",
                started_at=datetime.now(UTC),
            )
            try:
                with db.begin_nested():
                    db.add(row)
                    db.flush()
            except IntegrityError:
                raise Conflict("another trial is running or was started at the same moment") from None
            audit.record(
                db,
                actor,
                "trial.start",
                "trial",
                row.id,
                None,
                {"trial_key": key, "session_id": session.id, "schedule_index": index, "attempt": attempt, "spec": spec},
            )
            request = TrialRequest(
                trial_key=key,
                controller=spec["controller"],
                task=spec.get("simulated_as") or spec["task"],
                direction=spec["direction"],
                seed=trial_seed(study.seed, lead.enrolment_index, index, attempt),
                timeout_s=float(spec.get("timeout_s", 40.0)),
                leader=leader,
                participant_model=participant_model,
                instructions=_reading(study.definition, spec.get("label")) if leader == "simulated" else None,
                metadata={
                    "study": study.key,
                    "participant": lead.code,
                    "label": spec.get("label"),
                    "schedule_index": index,
                    "attempt": attempt,
                    # No database id: the same participant (code, index, seed) gives the same
                    # trial file on any server, whatever it ran before (a virtual study's checksums).
                },
                follower=spec.get("follower", "robot"),
                sighted=bool(spec.get("sighted", False)),
                controller_params=params,
            )
            return row.id, request

    def _choose(
        self,
        db: Any,
        session: Session,
        study: Study,
        schedule: dict[str, Any],
        schedule_index: int | None,
        task: str | None,
        direction: str | None,
    ) -> dict[str, Any]:
        state = session.state
        if state.startswith("competency_"):
            n = int(state[-1])
            label = schedule["competency_order"][n - 1]
            kind = task or "translation"
            if kind not in PRACTICE_DIRECTIONS:
                raise Conflict(f"practice task must be one of {', '.join(PRACTICE_DIRECTIONS)}")
            d = direction or PRACTICE_DIRECTIONS[kind][0]
            if d not in PRACTICE_DIRECTIONS[kind]:
                raise Conflict(f"direction {d!r} is not a direction of {kind} ({', '.join(PRACTICE_DIRECTIONS[kind])})")
            controllers = study.definition["controllers"]
            return {
                "index": -n,
                "practice": True,
                "block": 0,
                "label": label,
                "controller": controllers[label],
                "task": kind,
                "direction": d,
                "timeout_s": 40.0,
                "analysed": False,
            }
        block = block_of_state(state)
        if block is None:
            raise Conflict(f"trials run in a block or in competency training; the session is in {state!r}", state=state)
        remaining = sess.remaining_in_block(db, session, block)
        if not remaining:
            raise Conflict(f"every trial of block {block} is completed; advance the session", state=state)
        if schedule_index is None:
            chosen = remaining[:1]
        else:
            chosen = [t for t in remaining if t["index"] == schedule_index]
            if not chosen:
                raise Conflict(
                    f"trial {schedule_index} is not a trial still to run in block {block}; to run: "
                    f"{', '.join(str(t['index']) for t in remaining)}"
                )
        spec = dict(chosen[0])
        if study.kind == "hhi":
            # A dyad's run: the lab simulates the planar tasks with two simulated people.
            if not spec.get("simulated_as"):
                raise Conflict(
                    f"run {spec['index']} ({spec['task']}) is not a task the lab simulates; record it on hardware",
                    index=spec["index"],
                )
            spec.update(controller="human", follower="human", sighted=not spec.get("blind", True), timeout_s=40.0)
        return spec

    # -- stop, invalidate, e-stop ---------------------------------------------------------------
    def complete(self, attempt_id: int, actor: str, reason: str = "the operator saw the task done") -> dict[str, Any]:
        """End the running trial as completed: a real (hardware) or interactive leader has no
        simulated "done"; the experimenter says when the board is at the goal."""
        return self.stop(attempt_id, actor, reason, completed=True)

    def stop(self, attempt_id: int, actor: str, reason: str = "operator", *, completed: bool = False) -> dict[str, Any]:
        with self.database.session() as db:
            a = db.get(TrialAttempt, attempt_id)
            if a is None:
                raise NotFound(f"no trial attempt {attempt_id}")
            if a.state != "running":
                raise Conflict(f"trial {a.trial_key} is {a.state}, not running", state=a.state)
            self._own(a)
            key = a.trial_key
            audit.record(
                db,
                actor,
                "trial.complete_requested" if completed else "trial.stop_requested",
                "trial",
                a.id,
                {"state": "running"},
                {"reason": reason},
            )
        if not self.runner.stop_trial(key, reason, completed=completed):
            # The control process does not run it (it crashed or restarted): end it here.
            self._end(attempt_id, "aborted", f"stopped ({reason}); the control process was not running it", actor=actor)
        with self.database.session() as db:
            a = db.get(TrialAttempt, attempt_id)
            assert a is not None
            return sess.attempt_view(a)

    def _own(self, a: TrialAttempt) -> None:
        """A running trial is stopped by the site whose robot runs it."""
        if a.site != self.site:
            raise Conflict(
                f"trial {a.trial_key} runs at site {a.site!r}; stop it there (this is site {self.site!r})", site=a.site
            )

    def estop(self, actor: str, reason: str) -> dict[str, Any]:
        """Stop the robot, latch and audit (:meth:`send_estop`, then :meth:`record_estop`)."""
        return self.record_estop(actor, reason, self.send_estop(reason))

    def send_estop(self, reason: str) -> str | None:
        """Tell the control process to stop, before anything else: no lock, no database (it must
        work while either is busy). Returns why it could not be sent, if it could not."""
        try:
            self.runner.estop(reason)
        except Exception as exc:
            return str(exc)
        return None

    def attach_journal(self, path: Path) -> None:
        """Keep the E-STOP latch in the journal at ``path`` and audit presses from their own
        thread (:mod:`server.core.estop_journal`): a press then touches no database."""
        self.journal = EstopJournal(path, self.site)
        self.audits = AuditQueue(self._audit_row)

    def _audit_row(self, row: dict[str, Any]) -> None:
        with self.database.session() as db:
            audit.record(db, row["actor"], row["action"], "control", None, None, row["after"])

    def record_estop(self, actor: str, reason: str, error: str | None) -> dict[str, Any]:
        """The E-STOP latches: no trial starts until an operator resets it (:meth:`reset_estop`).
        With a journal, the latch is on disk before this returns and the audit row follows from
        its own thread; no database is waited for."""
        after: dict[str, Any] = {"reason": reason, "error": error, "site": self.site}
        at = datetime.now(UTC).isoformat()
        journal: str = "none"
        if self.journal is not None:
            try:
                entry = self.journal.append("estop", actor, reason, error=error)
            except OSError as exc:
                journal = f"not written: {exc.strerror or exc}"  # latched in memory all the same
                log.error("the E-STOP journal %s could not be written: %s", self.journal.path, exc)
            else:
                at, journal = entry["at"], "written"
                after["journal_id"] = entry["id"]
        self._latch = {"latched": True, "at": at, "by": actor, "reason": reason}
        if self.audits is not None:
            self.audits.put({"actor": actor, "action": "control.estop", "after": after})
            audited = "queued"
        else:
            with self.database.session() as db:
                audit.record(db, actor, "control.estop", "control", None, None, after)
            audited = "written"
        return {
            "sent": error is None,
            "error": error,
            "estop": self.estop_state(),
            "journal": journal,
            "audit": audited,
        }

    def note_estop(self, entry: dict[str, Any], error: str | None, via: str, *, written: bool) -> None:
        """A press the E-STOP listener process answered (server/estop_process.py): it told the
        robot to stop and wrote ``entry`` to the journal (``written``); the latch is kept here
        too (no trial starts) and the press is audited when the database can take it."""
        actor, reason = str(entry.get("by") or "estop"), str(entry.get("reason") or "")
        press_id = entry.get("press_id")
        if isinstance(press_id, str):
            self._keep_presses([press_id])
        after: dict[str, Any] = {"reason": reason, "error": error, "site": self.site, "via": via}
        if written:
            after["journal_id"] = entry.get("id")
        self._latch = {
            "latched": True,
            "at": entry.get("at") or datetime.now(UTC).isoformat(),
            "by": actor,
            "reason": reason,
        }
        if self.audits is not None:
            self.audits.put({"actor": actor, "action": "control.estop", "after": after})
        else:
            with self.database.session() as db:
                audit.record(db, actor, "control.estop", "control", None, None, after)

    def _keep_presses(self, press_ids: list[str]) -> list[str]:
        """Keep these presses for the next reset to release in the control worker (bounded);
        returns those that were new."""
        with self._presses_lock:
            new = [p for p in press_ids if p not in self._latched_presses]
            self._latched_presses.extend(new[: max(0, MAX_RELEASED_PRESSES - len(self._latched_presses))])
        return new

    def _note_held_presses(self, press_ids: list[str], actor: str) -> None:
        """The control worker refused a start for presses it holds: any the server has not
        heard of (the listener's word lost, or a press over its rate limit, which it does not
        report) latch here now, and are audited, so that an operator's reset releases them."""
        new = self._keep_presses(press_ids)
        if not new:
            return
        reason = f"{len(new)} press(es) held by the control process that the server had not been told of"
        if not self.estop_state()["latched"]:
            self.record_estop(actor, reason, None)
        elif self.audits is not None:
            self.audits.put(
                {
                    "actor": actor,
                    "action": "control.estop",
                    "after": {"reason": reason, "error": None, "site": self.site, "via": "control process"},
                }
            )

    def reconcile_journal(self) -> int:
        """At start-up: audit every journal entry that has no audit row yet (a press answered
        while the database was locked, then a restart); returns how many."""
        if self.journal is None or self.audits is None:
            return 0
        entries = self.journal.entries()
        if not entries:
            return 0
        with self.database.session() as db:
            rows = db.scalars(
                select(AuditEntry)
                .where(AuditEntry.action.in_(("control.estop", "control.estop_reset")))
                .execution_options(yield_per=200)
            )
            known = {(r.after or {}).get("journal_id") for r in rows}
        missing = [e for e in entries if e["id"] not in known]
        for e in missing:
            action = "control.estop" if e["action"] == "estop" else "control.estop_reset"
            after = {
                "reason": e.get("reason"),
                "error": e.get("error"),
                "site": self.site,
                "journal_id": e["id"],
                "at": e.get("at"),
                "recovered": True,
            }
            self.audits.put({"actor": e.get("by") or "unknown", "action": action, "after": after})
        return len(missing)

    def load_estop_latch(self) -> dict[str, Any]:
        """Read the latch at the server's start: from the journal where it has this site's
        entries, else from the audit log: this site's newest E-STOP or reset decides, so a latch
        survives a restart and every change of it is audited (entries from before sites existed
        are the default site's)."""
        if self.journal is not None:
            latch = self.journal.latch()
            if latch is not None:
                self._latch = latch
                return dict(latch)
        with self.database.session() as db:
            rows = db.scalars(
                select(AuditEntry)
                .where(AuditEntry.action.in_(("control.estop", "control.estop_reset")))
                .order_by(AuditEntry.id.desc())
                .execution_options(yield_per=200)
            )
            row = next((r for r in rows if (r.after or {}).get("site", "main") == self.site), None)
            if row is None:
                self._latch = {"latched": False, "at": None, "by": None, "reason": None}
            else:
                at = utc_iso(row.at)
                self._latch = {
                    "latched": row.action == "control.estop",
                    "at": at,
                    "by": row.actor,
                    "reason": (row.after or {}).get("reason"),
                }
        return dict(self._latch)

    def estop_state(self) -> dict[str, Any]:
        """Whether an E-STOP is latched; kept by the service (asking costs no database connection:
        a request that opened a second one while holding its own could starve the pool)."""
        return self.load_estop_latch() if self._latch is None else dict(self._latch)

    def reset_estop(self, actor: str, reason: str) -> dict[str, Any]:
        """An operator releases the latch, saying why (audited)."""
        if not self.estop_state()["latched"]:
            raise Conflict("no E-STOP is latched")
        if self.audits is not None and not self.audits.flush(RESET_AUDIT_WAIT_S):
            # The presses' rows go first: the log keeps the order things happened in.
            raise Unavailable(
                f"the E-STOP's audit rows still wait for the database ({self.audits.pending}); retry the reset when it "
                "is free"
            )
        # Audited first (a reset the database cannot record is refused), then the journal: a
        # reset that did not reach the disk leaves the latch for the next start (the safe side).
        journal_id = uuid.uuid4().hex
        with self.database.session() as db:
            audit.record(
                db,
                actor,
                "control.estop_reset",
                "control",
                None,
                None,
                {"reason": reason, "site": self.site, **({"journal_id": journal_id} if self.journal else {})},
            )
        at = datetime.now(UTC).isoformat()
        if self.journal is not None:
            at = self.journal.append("reset", actor, reason, id=journal_id)["at"]
        self._latch = {"latched": False, "at": at, "by": actor, "reason": reason}
        with self._presses_lock:
            released, self._latched_presses = self._latched_presses, []
        try:
            self.runner.release_estop(released)  # the presses the control worker latched on its own line
        except Exception as exc:  # no worker (a fresh one holds none), or it is gone: nothing is held there
            log.warning(
                "the E-STOP reset could not be sent to the control process (%s); a fresh one holds no press", exc
            )
        return self.estop_state()

    def invalidate(self, attempt_id: int, actor: str, reason: str) -> dict[str, Any]:
        with self.database.session() as db:
            a = db.get(TrialAttempt, attempt_id)
            if a is None:
                raise NotFound(f"no trial attempt {attempt_id}")
            try:
                check_trial_transition(a.state, "invalid")
            except IllegalTransition as exc:
                raise Conflict(str(exc), allowed=list(exc.allowed)) from None
            if a.state == "running":
                self._own(a)
            session = sess.get(db, a.session_id)
            if (
                a.state == "completed"
                and a.schedule_index >= 0
                and block_of_state(session.state) != a.spec.get("block")
            ):
                raise Conflict(
                    f"trial {a.trial_key} belongs to block {a.spec.get('block')}, which the session has left"
                )
            before = a.state
            a.state, a.outcome, a.reason = "invalid", a.outcome or "invalid", fit(reason)
            a.ended_at = a.ended_at or datetime.now(UTC)
            key, was_running = a.trial_key, before == "running"
            audit.record(
                db, actor, "trial.invalidate", "trial", a.id, {"state": before}, {"state": "invalid", "reason": reason}
            )
            view = sess.attempt_view(a)
        if was_running:
            self.runner.stop_trial(key, f"invalidated: {reason}")
        return view

    def exclude(self, session_id: int, schedule_index: int, actor: str, reason: str) -> dict[str, Any]:
        """Leave a scheduled trial of the current block out, with a reason (audited): the block
        goes on without it, and the results and reports count it as excluded. A running trial must
        be stopped first; a completed one is not excluded (mark its attempt invalid to leave it out)."""
        with self.database.session() as db:
            session = sess.get(db, session_id, lock=True)
            block = block_of_state(session.state)
            if block is None:
                raise Conflict(
                    f"trials are excluded during a block; the session is in {session.state!r}", state=session.state
                )
            trial = next((t for t in parts.schedule_of(db, session)["trials"] if t["index"] == schedule_index), None)
            if trial is None:
                raise NotFound(f"session {session_id} has no scheduled trial {schedule_index}")
            if trial.get("block", 1) != block:
                raise Conflict(
                    f"trial {schedule_index} belongs to block {trial.get('block', 1)}, not the current block {block}"
                )
            tried = [a for a in sess.attempts(db, session) if a.schedule_index == schedule_index]
            if any(a.state == "running" for a in tried):
                raise Conflict(f"trial {schedule_index} is running; stop it first")
            if any(a.state == "completed" for a in tried):
                raise Conflict(
                    f"trial {schedule_index} is completed; mark its attempt invalid first if it is to be left out"
                )
            if schedule_index in sess.exclusions(db, session):
                raise Conflict(f"trial {schedule_index} is already excluded")
            row = TrialExclusion(session_id=session.id, schedule_index=schedule_index, reason=fit(reason), actor=actor)
            db.add(row)
            db.flush()
            after = {"schedule_index": schedule_index, "status": "excluded", "reason": reason, "attempts": len(tried)}
            audit.record(
                db,
                actor,
                "trial.exclude",
                "session",
                session.id,
                {"schedule_index": schedule_index, "status": "to do"},
                after,
            )
            return sess.view(db, session)

    # -- end --------------------------------------------------------------------------------------
    def on_ended(self, outcome: TrialOutcome) -> None:
        """The control process reports a trial's end (from the supervisor's dispatcher thread).

        It is stored now if the database lets it; if not (a lock held, the pool exhausted, the
        server unreachable), it is kept and retried in the background until it is, so the
        worker's outcome is never lost and the attempt never stays "running" once the database
        is back. ``pending_ends`` lists what waits (``/api/control`` shows it)."""
        try:
            self._store_end(outcome)
        except Exception as exc:
            log.error(
                "storing the end of trial %s failed (%s); kept, and retried every %.0f s",
                outcome.trial_key,
                exc,
                END_RETRY_S,
            )
            with self._pending_lock:
                self._pending[outcome.trial_key] = (outcome, str(exc))
                if self._retrier is None or not self._retrier.is_alive():
                    self._retrier = threading.Thread(target=self._retry_ends, name="trial-end-retry", daemon=True)
                    self._retrier.start()

    @property
    def pending_ends(self) -> list[dict[str, str]]:
        with self._pending_lock:
            return [{"trial_key": key, "error": error} for key, (_o, error) in self._pending.items()]

    def _retry_ends(self) -> None:
        while True:
            time.sleep(END_RETRY_S)
            with self._pending_lock:
                waiting = list(self._pending.values())
            if not waiting:
                return
            for outcome, _error in waiting:
                try:
                    self._store_end(outcome)
                except Exception as exc:
                    with self._pending_lock:
                        self._pending[outcome.trial_key] = (outcome, str(exc))
                    continue
                log.warning("the end of trial %s is stored now", outcome.trial_key)
                with self._pending_lock:
                    self._pending.pop(outcome.trial_key, None)

    def _store_end(self, outcome: TrialOutcome) -> None:
        with self.database.session() as db:
            a = db.scalar(select(TrialAttempt).where(TrialAttempt.trial_key == outcome.trial_key))
            if a is None:
                log.warning("the control process ended trial %s, which the database does not know", outcome.trial_key)
                return
            a.trial_file = outcome.path or a.trial_file
            a.checksum = outcome.checksum or a.checksum
            if outcome.result or outcome.samples:
                t_metrics = time.thread_time()
                computed = paper_metrics(outcome.path)
                result = dict(outcome.result)
                if isinstance(
                    result.get("cpu_s"), dict
                ):  # where the trial's CPU went; the server adds its metrics' share
                    result["cpu_s"] = {**result["cpu_s"], "metrics": time.thread_time() - t_metrics}
                a.metrics = {**result, "samples": outcome.samples, **computed}
            if a.metrics and outcome.outcome != "completed":
                a.metrics = _not_completed(a.metrics, outcome.outcome)
            if a.state == "running":
                state = "completed" if outcome.outcome == "completed" else "aborted"
                before = a.state
                a.state, a.outcome = state, outcome.outcome
                a.reason = fit(outcome.reason if state == "completed" else f"{outcome.outcome}: {outcome.reason}")
                a.ended_at = datetime.now(UTC)
                audit.record(
                    db,
                    "control",
                    "trial.end",
                    "trial",
                    a.id,
                    {"state": before},
                    {
                        "state": state,
                        "outcome": outcome.outcome,
                        "reason": outcome.reason,
                        "checksum": outcome.checksum,
                    },
                )

    def _end(self, attempt_id: int, state: str, reason: str, *, actor: str) -> None:
        with self.database.session() as db:
            a = db.get(TrialAttempt, attempt_id)
            if a is None or a.state != "running":
                return
            a.state, a.outcome, a.reason, a.ended_at = state, state, fit(reason), datetime.now(UTC)
            audit.record(
                db, actor, "trial.end", "trial", a.id, {"state": "running"}, {"state": state, "reason": reason}
            )

    def recover(self) -> int:
        """After a restart: every attempt of this site still 'running' died with the old server;
        abort it (another site's running trial is that site's)."""
        with self.database.session() as db:
            stale = list(
                db.scalars(select(TrialAttempt).where(TrialAttempt.state == "running", TrialAttempt.site == self.site))
            )
            for a in stale:
                a.state, a.outcome, a.ended_at = "aborted", "aborted", datetime.now(UTC)
                a.reason = "the server stopped while the trial was running"
                a.checksum = a.checksum or _checksum_of(a.trial_file)
                if a.trial_file and not a.metrics:  # what the partial file holds, as a crashed worker's trial gets
                    a.metrics = _not_completed(paper_metrics(a.trial_file), "aborted")
                audit.record(
                    db,
                    "system",
                    "trial.recover",
                    "trial",
                    a.id,
                    {"state": "running"},
                    {"state": "aborted", "reason": a.reason},
                )
            return len(stale)


def _not_completed(metrics: dict[str, Any], outcome: str) -> dict[str, Any]:
    """No completion time for a trial the leader never called done (the board may have passed
    95 % on its way elsewhere); the motion's own window stays in t_start/t_end."""
    if metrics.get("completion_time_s") is None:
        return metrics
    why = {**(metrics.get("not_computable") or {}), "completion_time_s": f"the trial did not complete ({outcome})"}
    return {**metrics, "completion_time_s": None, "not_computable": why}


def _checksum_of(path: str | None) -> str | None:
    """The SHA-256 of a trial file left by a server that stopped mid-trial (written beside it, as
    the supervisor does after a worker's crash); None when there is no file to sum."""
    if not path:
        return None
    from control.runtime.recorder import write_checksum

    try:
        return write_checksum(path)
    except OSError:
        return None


def get(db: Any, attempt_id: int) -> TrialAttempt:
    a = db.get(TrialAttempt, attempt_id)
    if a is None:
        raise NotFound(f"no trial attempt {attempt_id}")
    return a


def recorded_file(a: TrialAttempt, data_dir: Path) -> Path:
    """The attempt's trial file on this server's disk (a relative path is the data directory's);
    :class:`NotFound` when the attempt recorded none or the file is gone."""
    if not a.trial_file:
        raise NotFound(f"trial {a.trial_key} has no recorded file ({a.state}: {a.reason or 'no reason given'})")
    path = Path(a.trial_file)
    path = path if path.is_absolute() else data_dir / path
    if not path.is_file():
        raise NotFound(f"the file of trial {a.trial_key} is missing: {path.name} is not in the data directory")
    return path


def file_view(a: TrialAttempt, data_dir: Path, points: int) -> dict[str, Any]:
    """What the console's trial card and replay draw (:func:`server.analysis.trialfile.view`);
    :class:`Invalid` for a file that cannot be read."""
    from server.analysis.series import AnalysisError
    from server.analysis.trialfile import view

    try:
        return {"trial_key": a.trial_key, "state": a.state, **view(recorded_file(a, data_dir), points=points)}
    except AnalysisError as exc:
        raise Invalid(f"trial {a.trial_key}: {exc}") from None


def download(a: TrialAttempt, data_dir: Path, fmt: str) -> bytes:
    """The trial file as one table with units in its column names, in ``fmt`` (arrow, csv,
    parquet), or as MCAP (``mcap``: its log times from the attempt's start, UTC)."""
    from server.analysis.series import AnalysisError
    from server.analysis.trialfile import encode, table

    try:
        if fmt == "mcap":
            from server.analysis.trialmcap import encode_mcap

            start_ns = 0 if a.started_at is None else round(as_utc(a.started_at).timestamp() * 1e9)
            return encode_mcap(recorded_file(a, data_dir), start_ns=start_ns)
        return encode(table(recorded_file(a, data_dir)), fmt)
    except AnalysisError as exc:
        raise Invalid(f"trial {a.trial_key}: {exc}") from None


def show_in_view(a: TrialAttempt, data_dir: Path, t_s: float, runner: TrialRunner) -> dict[str, Any]:
    """Put the 3D view where the attempt's recording was at ``t_s`` (the console's replay)."""
    from server.analysis.series import AnalysisError
    from server.analysis.trialfile import pose_at

    try:
        pose = pose_at(recorded_file(a, data_dir), t_s)
    except AnalysisError as exc:
        raise Invalid(f"trial {a.trial_key}: {exc}") from None
    shown = runner.show_pose(a.trial_key, pose["t_s"], pose["board_pose"], pose["base_pose"])
    return {**pose, "shown": shown, "why": None if shown else "the 3D view shows the running trial, or there is none"}


def _parameters(definition: dict[str, Any], label: str | None) -> dict[str, Any]:
    """The controller parameters the study file sets for the partner ``label``
    (``parameters.<label>``; checked when the study was loaded), or none."""
    given = (definition.get("parameters") or {}).get(label) if label else None
    return dict(given) if isinstance(given, dict) else {}


def _reading(definition: dict[str, Any], label: str | None) -> dict[str, Any] | None:
    """How the simulated participant reads the operating instructions it was given for the
    partner ``label`` (the study file's ``instructions.<label>.simulated``), or none."""
    given = (definition.get("instructions") or {}).get(label) if label else None
    reading = given.get("simulated") if isinstance(given, dict) else None
    return dict(reading) if isinstance(reading, dict) else None
