"""``comanip virtual-study``: simulated participants run the whole protocol through the REST API.

Each worker is a real ``comanip serve`` (its own data directory, SQLite database and supervised
sim control process); a virtual operator drives it exactly as a script would: enrol, consent,
demographics, competency practice on both controllers, both blocks (every scheduled trial, run
again when it aborts, up to the study's ``max_attempts_per_trial``), both surveys answered from
the participant's link, debrief. The workers run in parallel (``--workers``), each taking the
next participant when it is free (:func:`dispatch`); every participant is enrolled at its own
index, so the results follow from the seed alone, kept in ``OUT/participants/`` as each finishes
(``--resume OUT`` goes on with a run), and pooled into one analysis and one report.

The participants: each has human-model parameters drawn from its seed
(:class:`control.humans.params.ParticipantParams`, the population fitted to the paper's human
data only), passed with every trial, and a survey model. The same person model meets every
partner; what it learns is :mod:`control.humans.adaptation`'s one rule, fed after each attempt
with what its leader felt and saw in it (the trial result's ``leader_experience``), per partner
as the participant knows it (A or B; the human partner in a dyad study), from the competency
practice and the first four trials of each task type. The habits it held are in each attempt's
``participant_model`` and ``leader_learned``, and the JSON's ``learned`` says what each
participant ended with per partner.

**Failures are counted, not hidden**: ``per_controller`` gives, per controller and task type,
every attempt's outcome (completed, timed out, aborted, excluded) and the scheduled trials that
reached the attempt cap without completing, beside the means of the analysed trials.

**The survey is a model output** (``survey_model`` in the JSON says so, with its weights), not a
measurement. After a block the participant rates each statement from what it
experienced with that controller, as standardised deviations from a human partner:

* ``slow``: the mean completion time of its completed trials, ``(t_c - 8 s) / 3 s``;
* ``fail``: the share of its attempts that did not complete, over 0.3;
* ``force``: the mean force the board pulled with (``avg_force``), ``(F - 12 N) / 6 N``;
* ``confusion``: the leader's corrections per trial (times it saw the board go the wrong way and
  pushed back), ``(c - 1) / 1``;
* ``jerk``: the mean deviation from the minimum-jerk movement (``mje_mean``), ``(e - 0.05) / 0.05``.

A rating is ``round(base + leniency + SURVEY_SCALE sum_k w_k z_k + noise)`` clipped to 1..5, with the
statement's base (3.5; 3.0 for "too slow" and "confusion"; 4.3 for "safe"), the person's
leniency ~ N(0, 0.4) and answer noise ~ N(0, 0.5); the weights ``w`` (:data:`SURVEY_WEIGHTS`)
say which experience each statement is about (slow trials lower "fast enough" and raise "too
slow"; corrections raise "confusion" and lower "correct direction"; strong forces lower "good
force amount" and "safe"; ...). Statements the model does not know get ``base + leniency + noise``.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import hashlib
import json
import math
import os
import re
import shutil
import sys
import tempfile
import threading
import time
import tomllib
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from control.errors import ComanipError
from control.humans.adaptation import Learner
from control.humans.instructions import Reading
from control.humans.params import ParticipantParams
from experiments.localserver import LocalServer
from server.analysis import study as study_analysis
from server.analysis.report import write_report
from server.analysis.study import never_completed_slots, outcome_summary
from server.client import ComanipClient
from server.crud.participants import CODE_ALPHABET
from server.protocol.bundled import bundled_toml

PASSWORD = "virtual-study-operator"
STUDY_KEY = "virtual"
MAX_ATTEMPTS = 2
# Competency practice with each partner ends once the competency task is done, or after this many
# attempts (the paper: practice "until they were able to complete a competency task"; it gives no cap).
COMPETENCY_ATTEMPTS = 6
TRIAL_TIMEOUT_S = 25.0
BASES = {"too_slow": 3.0, "confusing": 3.0, "safe": 4.3}
# The experience terms' overall weight: set so that the EVIC-NNPC effect sizes come out of the
# paper's size (Table survey_stat_sig: "very small" to "medium", one p < 0.05 of 12) rather than
# the several "huge" effects unscaled weights gave. A modelling choice, not a measurement.
SURVEY_SCALE = 0.35
LENIENCY_STD = 0.4
ANSWER_NOISE_STD = 0.5
SURVEY_WEIGHTS: dict[str, dict[str, float]] = {
    "helpful": {"slow": -0.5, "fail": -0.8, "confusion": -0.3},
    "fast_enough": {"slow": -0.8},
    "too_slow": {"slow": 0.8},
    "confusing": {"confusion": 0.7, "fail": 0.5},
    "correct_task": {"confusion": -0.5, "fail": -0.6},
    "safe": {"force": -0.3, "fail": -0.4},
    "correct_speed": {"slow": -0.4, "fail": -0.3},
    "correct_direction": {"confusion": -0.6, "jerk": -0.3},
    "good_force_amount": {"force": -0.7},
    "predictable": {"jerk": -0.4, "confusion": -0.4},
    "better_than_alone": {"slow": -0.4, "fail": -0.4},
    "equal_share": {"force": -0.4, "slow": -0.2},
}
DEMOGRAPHIC_FIELDS = ("mechanical engineering", "computer science", "physics", "biology", "psychology")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string (JSON's escapes are TOML's)
    return repr(v)


def _toml_table(name: str, table: Mapping[str, Any], lines: list[str]) -> None:
    """``table`` as TOML under ``[name]`` (the top level for ""): its values, then its sub-tables,
    then its arrays of tables."""
    if name:
        lines.append(f"[{name}]")
    for k, v in table.items():
        if not isinstance(v, (dict, list)):
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v in table.items():
        if isinstance(v, dict):
            _toml_table(f"{name}.{k}" if name else k, v, lines)
    for k, v in table.items():
        if isinstance(v, list):
            for item in v:
                lines.append(f"[[{name}.{k}]]" if name else f"[[{k}]]")
                lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in item.items()]


READINGS = ("primary", "alternative")


def study_toml(
    kind: str,
    trial_timeout_s: float = TRIAL_TIMEOUT_S,
    trials: int | None = None,
    max_attempts: int = MAX_ATTEMPTS,
    reading: str = "primary",
) -> str:
    """The paper's study definition as bundled, with a cap on repeats and a trial timeout (a
    virtual participant whose trials keep failing must not stall the study: the paper's dyads
    took about 7 s a trial, so a simulated trial not done in 25 s has failed). ``trials``: a
    pilot with that many trials of each task type each way (``hri``; the paper: 3) or runs of
    each task in each condition (``hhi``; the paper: 3). ``max_attempts``: the attempts at each
    scheduled trial (``hri``) before it is left as never completed. ``reading``: how the
    simulated participants read the operating instructions, the study file's ``simulated``
    reading (``primary``) or its ``simulated_alternative`` (``alternative``, the sensitivity run)."""
    if reading not in READINGS:
        raise ComanipError(f"unknown reading {reading!r}; expected one of: {', '.join(READINGS)}")
    raw = bundled_toml("studies", kind, "study")
    for task_type in raw.get("task_types", []):
        task_type["timeout_s"] = trial_timeout_s
        if trials is not None:
            task_type["trials_per_direction"] = trials
    if trials is not None and kind == "hhi":
        raw["runs_per_task"] = 2 * trials
    if kind == "hri":
        raw["max_attempts_per_trial"] = max_attempts
    else:
        raw.pop("max_attempts_per_trial", None)  # a dyad's runs are repeated until they complete
    if kind == "hhi":
        raw["tasks"] = [
            t for t in raw.get("tasks", []) if t.get("simulated_as")
        ]  # the lab simulates the planar tasks only
    for given in (raw.get("instructions") or {}).values():
        if reading == "alternative" and given.get("simulated_alternative") is not None:
            given["simulated"] = given["simulated_alternative"]
    lines: list[str] = []
    _toml_table("", raw, lines)
    return "\n".join(lines) + "\n"


def _readings(kind: str, reading: str) -> dict[str, Any]:
    """Each blinded label's operating instructions as the simulated participants read them in
    this run (the study file's words beside the reading)."""
    given = tomllib.loads(study_toml(kind, reading=reading)).get("instructions") or {}
    # (Whole, as the person reads it: a choice the file leaves out is stated with its default.)
    return {
        label: {
            "translate": v.get("translate"),
            "rotate": v.get("rotate"),
            "reading": Reading.from_dict(v["simulated"]).to_dict() if v.get("simulated") else None,
        }
        for label, v in given.items()
    }


def participant_code(seed: int, index: int) -> str:
    """A virtual participant's code, from the run's seed and its index (``V-`` and six of the
    server's code letters): the same seed gives the same codes, and so the same trial file names,
    learned habits' keys and checksums."""
    digest = hashlib.sha256(f"comanip-virtual:{seed}:{index}".encode()).digest()
    return "V-" + "".join(CODE_ALPHABET[b % len(CODE_ALPHABET)] for b in digest[:6])


class VirtualParticipant:
    def __init__(self, seed: int, index: int) -> None:
        self.seed, self.index = seed, index
        self.code = participant_code(seed, index)
        self.rng = np.random.default_rng([seed, index])
        self.params = ParticipantParams.sample(self.rng)
        self.leniency = float(self.rng.normal(0.0, LENIENCY_STD))
        self.learner = Learner()

    def model(self, partner: str | None = None) -> dict[str, float | str]:
        """The person as it meets ``partner``: its drawn parameters and the habits learned with it."""
        params = self.params.with_learned(**self.learner.current(partner)) if partner is not None else self.params
        return {k: v for k, v in params.__dict__.items() if isinstance(v, (int, float, str))}

    def learn(self, attempt: Mapping[str, Any], *, practice: bool) -> None:
        spec = attempt.get("spec") or {}
        metrics = attempt.get("metrics") or {}
        self.learner.update(
            partner_of(spec),
            str(spec.get("simulated_as") or spec.get("task")),
            metrics.get("leader_experience"),
            practice=practice,
        )

    def demographics(self) -> dict[str, Any]:
        return {
            "age": int(self.rng.integers(18, 24)),
            "gender": str(self.rng.choice(["female", "male"], p=[0.25, 0.75])),
            "handedness": self.params.handedness,
            "field_of_study": str(self.rng.choice(DEMOGRAPHIC_FIELDS)),
            "robot_familiarity": int(self.rng.integers(1, 4)),
        }

    def experience(self, attempts: Sequence[Mapping[str, Any]]) -> dict[str, float]:
        done = [a for a in attempts if a["state"] == "completed" and a.get("metrics")]

        def mean(key: str, default: float) -> float:
            values = [
                float(a["metrics"][key])
                for a in done
                if isinstance(a["metrics"].get(key), (int, float)) and math.isfinite(a["metrics"][key])
            ]
            return float(np.mean(values)) if values else default

        failed = sum(1 for a in attempts if a["state"] == "aborted")
        return {
            "slow": (mean("completion_time_s", 16.0) - 8.0) / 3.0,
            "fail": (failed / max(1, len(attempts))) / 0.3,
            "force": (mean("avg_force", 12.0) - 12.0) / 6.0,
            "confusion": (mean("leader_corrections", 1.0) - 1.0) / 1.0,
            "jerk": (mean("mje_mean", 0.05) - 0.05) / 0.05,
        }

    def answers(self, items: list[str], attempts: Sequence[Mapping[str, Any]]) -> dict[str, int]:
        z = self.experience(attempts)
        out = {}
        for item in items:
            score = (
                BASES.get(item, 3.5)
                + self.leniency
                + SURVEY_SCALE * sum(w * z[k] for k, w in SURVEY_WEIGHTS.get(item, {}).items())
                + self.rng.normal(0.0, ANSWER_NOISE_STD)
            )
            out[item] = int(min(5, max(1, round(score))))
        return out


def competency_summary(
    records: Sequence[Mapping[str, Mapping[str, Any]]], labels: Mapping[str, str]
) -> dict[str, dict[str, Any]]:
    """Per controller, how the participants' competency training went: how many became competent
    within the attempt cap, and the attempts it took (``records``: each participant's per label)."""
    out: dict[str, dict[str, Any]] = {}
    for label in sorted({lab for r in records for lab in r}):
        tried = [r[label] for r in records if label in r]
        out[labels.get(label, label)] = {
            "label": label,
            "participants": len(tried),
            "competent": sum(1 for x in tried if x.get("competent")),
            "attempts_mean": float(np.mean([x.get("attempts", 0) for x in tried])) if tried else None,
            "attempt_cap": COMPETENCY_ATTEMPTS,
        }
    return out


def partner_of(spec: Mapping[str, Any]) -> str:
    """The partner as the participant knows it: the controller's label (A/B), or the human."""
    if spec.get("label"):
        return str(spec["label"])
    if "blind" in spec:
        return "human-blind" if spec["blind"] else "human-sighted"
    return str(spec.get("controller") or "partner")


def run_participant(api: ComanipClient, study: str, vp: VirtualParticipant) -> dict[str, Any]:
    """One participant's (or dyad's) whole session through the REST API; returns what happened."""
    p = api.enrol(study, enrolment_index=vp.index, code=vp.code)
    people: list[Mapping[str, Any]] = list(p.get("dyad") or []) or [p]
    for member in people:
        api.consent(member["id"], "virtual-1")
    for member in people:
        api.demographics(member["id"], **vp.demographics())
    sid = p["session_id"]
    schedule = api.session(sid)["schedule"]
    # The survey's respondent: the participant, or the dyad's leader (coin flip at enrolment).
    respondent = people[1] if schedule.get("leader") == "participant_2" else people[0]
    token = api.link(respondent["id"])
    trials = 0
    cpu: dict[str, float] = {}
    competency: dict[str, dict[str, Any]] = {}
    while True:
        s = api.session(sid)
        state = s["state"]
        if state.startswith("competency_"):
            # The paper's competency training: practice with the partner until the competency
            # task (the board lined up with the tape from a translated and rotated start) is
            # done, learning from every attempt; at most COMPETENCY_ATTEMPTS.
            partner = _competency_partner(schedule, state)
            tries = competency.setdefault(str(partner), {"attempts": 0, "competent": False})
            while tries["attempts"] < COMPETENCY_ATTEMPTS and not tries["competent"]:
                direction = ("left", "right")[tries["attempts"] % 2]
                t = api.start_trial(sid, task="competency", direction=direction, participant_model=vp.model(partner))
                ended = api.wait_trial(t["id"], timeout_s=900)
                vp.learn(_tally(cpu, ended), practice=True)
                tries["attempts"] += 1
                tries["competent"] = ended.get("state") == "completed"
                trials += 1
            api.advance(sid, s["next"])
        elif state.startswith("block_"):
            while not (s := api.session(sid))["can_advance"]:
                upcoming = _next_trial(s)
                t = api.start_trial(sid, participant_model=vp.model(partner_of(upcoming) if upcoming else None))
                vp.learn(_tally(cpu, api.wait_trial(t["id"], timeout_s=900)), practice=False)
                trials += 1
            api.advance(sid, s["next"])
        elif state.startswith("survey_"):
            index = int(state[-1])
            form = api.participant_survey(token)
            block = [t for t in s["trials"] if t.get("block") == index]
            attempts = [a for t in block for a in t["attempts"]]
            api.participant_submit(token, index, vp.answers([i["id"] for i in form["instrument"]["items"]], attempts))
        elif state == "complete":
            codes = [str(m["code"]) for m in people]
            return {
                "participant": p["code"],
                "codes": codes,
                "index": vp.index,
                "trials": trials,
                "learned": vp.learner.habits,
                "learning": vp.learner.history,
                "competency": competency,
                "cpu_s": cpu,
            }
        elif s["next"] is not None:
            api.advance(sid, s["next"])
        else:
            raise ComanipError(f"session {sid} is stuck in {state!r}: {s['waiting_for']}")


def _tally(cpu: dict[str, float], attempt: Mapping[str, Any]) -> Mapping[str, Any]:
    """Add an ended attempt's CPU split (its ``metrics["cpu_s"]``) and simulated time to ``cpu``."""
    metrics = attempt.get("metrics") or {}
    for part, seconds in (metrics.get("cpu_s") or {}).items():
        cpu[part] = cpu.get(part, 0.0) + float(seconds)
    cpu["sim_time"] = cpu.get("sim_time", 0.0) + float(metrics.get("sim_time_s") or 0.0)
    cpu["attempts"] = cpu.get("attempts", 0.0) + 1.0
    return attempt


def _competency_partner(schedule: dict[str, Any], state: str) -> str | None:
    order = schedule.get("competency_order") or []
    i = int(state.rsplit("_", 1)[-1]) - 1
    return str(order[i]) if 0 <= i < len(order) else None


def _next_trial(session: Mapping[str, Any]) -> Mapping[str, Any] | None:
    """The spec of the block's next trial to run (what the participant is about to meet)."""
    block = int(session["state"].rsplit("_", 1)[-1])
    for trial in session["trials"]:
        if int(trial.get("block", 1)) == block and trial.get("status") == "to do":
            return dict(trial)
    return None


class WorkerLost(Exception):
    """A worker that can no longer run anything: its Ray actor or its node died, or Ray could not
    place it. The participant it held goes back to the queue without losing a try."""


def _home_path(path: str | Path | None, base: Path) -> str | None:
    """``path`` (a file under a worker's ``base``) relative to ``base``, ``None`` if it is not there."""
    if not path:
        return None
    try:
        return Path(path).resolve().relative_to(base.resolve()).as_posix()
    except ValueError:
        return None


class _Worker:
    """One worker: a real server (its own data directory, database and simulated lab) that runs
    participants one at a time; after a failure its server is replaced by a fresh one. Its
    servers live in ``root/NAME`` (``NAME``: ``worker-N``, then ``worker-N.1``, ... after each
    failure)."""

    def __init__(
        self,
        root: Path,
        number: int,
        kind: str,
        trials: int | None,
        max_attempts: int,
        reading: str = "primary",
        *,
        name: str | None = None,
    ) -> None:
        self.root, self.number, self.kind, self.trials, self.max_attempts, self.reading = (
            root,
            number,
            kind,
            trials,
            max_attempts,
            reading,
        )
        self.name = name or f"worker-{number}"
        self.server: LocalServer | None = None
        self.api: ComanipClient | None = None
        self.generation = 0
        self.start_s: list[float] = []
        self.busy_s = 0.0

    @property
    def where(self) -> Path:
        """The folder of the server this worker runs now (or will start next)."""
        return self.root / (self.name if self.generation == 0 else f"{self.name}.{self.generation}")

    def _start(self) -> ComanipClient:
        if self.api is None:
            t0 = time.perf_counter()
            self.server = LocalServer(
                self.where,
                password=PASSWORD,
                realtime=False,
                viser=False,
                studies={
                    STUDY_KEY: study_toml(
                        self.kind, trials=self.trials, max_attempts=self.max_attempts, reading=self.reading
                    )
                },
            )
            self.server.start()
            self.api = ComanipClient(self.server.url)
            self.api.login("admin", PASSWORD)
            self.start_s.append(time.perf_counter() - t0)
        return self.api

    def run(self, vp: VirtualParticipant) -> dict[str, Any]:
        """One participant's whole session, then what the pooled analysis needs of it. Its trial
        files are named in ``files`` (path under this worker's root -> SHA-256) and by each row's
        and attempt's ``trial_path``."""
        t0 = time.perf_counter()
        api = self._start()
        done = run_participant(api, STUDY_KEY, vp)
        codes = set(done["codes"])
        assert self.server is not None
        base, data = self.root, self.server.root / "data"
        rows = [
            {**r, "trial_path": _home_path(r.get("trial_file"), base)}
            for r in api.request("GET", f"/api/studies/{STUDY_KEY}/statistics")["trials"]
            if r.get("participant") in codes
        ]
        # Each attempt with how its follower read the leader (the metrics export: failed attempts too).
        reads = {m["trial_key"]: m for m in api.export(STUDY_KEY, "metrics") if m.get("participant") in codes}
        attempts = [
            {
                **a,
                **{k: reads.get(a["trial_key"], {}).get(k) for k in ("sim_time_s", "follower_mode_changes")},
                "trial_path": _home_path(data / a["trial_file"], base) if a.get("trial_file") else None,
            }
            for a in api.export(STUDY_KEY, "trials")
            if a.get("participant") in codes
        ]
        files = {a["trial_path"]: a.get("checksum") for a in attempts if a["trial_path"]}
        surveys = [r for r in api.export(STUDY_KEY, "surveys") if r.get("participant") in codes]
        labels = dict(api.request("GET", f"/api/studies/{STUDY_KEY}")["definition"].get("controllers") or {})
        self.busy_s += time.perf_counter() - t0
        return {
            "index": vp.index,
            "participant": done,
            "rows": rows,
            "attempts": attempts,
            "surveys": surveys,
            "labels": labels,
            "files": files,
            "worker": self.number,
            "seconds": time.perf_counter() - t0,
        }

    def bring_home(self, record: dict[str, Any], root: Path) -> None:
        """The record's trial files are in ``root`` already (this worker's root is the run's)."""

    def discard(self) -> None:
        """Stop the server (after a failure: the next participant gets a fresh one)."""
        if self.api is not None:
            with contextlib.suppress(Exception):
                self.api.close()
        if self.server is not None:
            with contextlib.suppress(Exception):
                self.server.stop()
        self.server, self.api = None, None
        self.generation += 1

    def replace(self) -> None:
        """A local worker is never lost (:class:`WorkerLost` is Ray's)."""
        raise WorkerLost(f"worker {self.number} cannot be replaced")

    def close(self) -> None:
        self.discard()


# Marks the run's --out; an actor that finds it (with the run's token) on its own node shares
# --out with this process and writes there, any other keeps its data in a temporary folder and
# its participants' trial files are copied home.
OUT_MARKER = ".comanip-out"
# How long Ray may take to place a worker's actor (one CPU) before the worker leaves the pool.
PLACE_TIMEOUT_S = 120.0
# How often a lost worker (its actor or node died) is replaced before it leaves the pool.
REPLACEMENTS = 3


def _ray_errors() -> tuple[type[BaseException], type[BaseException]]:
    """Ray's base error and its error for an exception raised by the task itself (a
    participant's failure, not the worker's)."""
    import ray.exceptions

    return ray.exceptions.RayError, ray.exceptions.RayTaskError


class _RayWorker:
    """A worker whose server and simulated lab run in a Ray actor (on whichever node Ray puts it):
    the same :class:`_Worker` there, driven from here through the same :func:`dispatch`.

    ``make(name)`` creates an actor. It is placed when first needed, within
    ``place_timeout_s``; an actor that dies (its node lost) is replaced by a new one, up to
    ``replacements`` times, before this worker leaves the pool (:class:`WorkerLost`)."""

    def __init__(
        self,
        make: Any,
        number: int,
        *,
        place_timeout_s: float = PLACE_TIMEOUT_S,
        replacements: int = REPLACEMENTS,
    ) -> None:
        self.make, self.number = make, number
        self.place_timeout_s, self.replacements = place_timeout_s, replacements
        self.actor: Any = None
        self.replaced = 0
        self.shared = False
        self.node: str | None = None
        # Server start times and busy time: of the actors this worker had before (as last heard
        # from them), and of the one it has now (its own running totals).
        self.before: tuple[list[float], float] = ([], 0.0)
        self.now: tuple[list[float], float] = ([], 0.0)

    @property
    def start_s(self) -> list[float]:
        return self.before[0] + self.now[0]

    @property
    def busy_s(self) -> float:
        return self.before[1] + self.now[1]

    def _heard(self, stats: dict[str, Any]) -> None:
        self.now = (list(stats["start_s"]), float(stats["busy_s"]))

    @property
    def name(self) -> str:
        return f"worker-{self.number}" if self.replaced == 0 else f"worker-{self.number}r{self.replaced}"

    def _call(self, method: str, *args: Any, timeout: float | None = None) -> Any:
        import ray

        error, task_error = _ray_errors()
        try:
            return ray.get(getattr(self.actor, method).remote(*args), timeout=timeout)
        except task_error:
            raise  # raised by the session itself: the participant's failure
        except error as exc:
            first = next(iter(str(exc).splitlines()), "")
            raise WorkerLost(f"worker {self.number}: {type(exc).__name__}: {first}") from exc

    def _place(self) -> None:
        if self.actor is not None:
            return
        import ray

        self.actor = self.make(self.name)
        try:
            info = self._call("ready", timeout=self.place_timeout_s)
        except WorkerLost as exc:
            self._kill()
            if isinstance(exc.__cause__, ray.exceptions.GetTimeoutError):
                raise WorkerLost(
                    f"worker {self.number}: Ray did not place its actor (1 CPU) within {self.place_timeout_s:.0f} s: "
                    "the cluster has fewer free CPUs than workers"
                ) from None
            raise
        self.shared, self.node = bool(info["shared"]), str(info["node"])

    def _kill(self) -> None:
        import ray

        if self.actor is not None:
            with contextlib.suppress(Exception):
                ray.kill(self.actor, no_restart=True)
        self.actor = None
        self.before, self.now = (self.start_s, self.busy_s), ([], 0.0)

    def run(self, vp: VirtualParticipant) -> dict[str, Any]:
        self._place()
        record = dict(self._call("run", vp.seed, vp.index))
        return {**record, "node": self.node}

    def bring_home(self, record: dict[str, Any], root: Path) -> None:
        """Copy the record's trial files from the actor's node into ``root`` (each checked
        against its SHA-256), unless the actor writes to ``root`` itself."""
        if self.shared:
            return
        written: list[Path] = []
        try:
            for path, checksum in sorted(record.get("files", {}).items()):
                data = bytes(self._call("read", path))
                if checksum and hashlib.sha256(data).hexdigest() != checksum:
                    raise RuntimeError(f"{path} came home with another checksum than its server gave it")
                target = root / path
                target.parent.mkdir(parents=True, exist_ok=True)
                tmp = target.with_name(f".{target.name}.tmp")
                tmp.write_bytes(data)
                os.replace(tmp, target)
                written.append(target)
        except BaseException:
            for f in written:  # the participant runs again elsewhere: no half of its files stays
                with contextlib.suppress(OSError):
                    f.unlink()
            raise

    def discard(self) -> None:
        """After a failed session: a fresh server in the same actor."""
        if self.actor is None:
            return
        with contextlib.suppress(WorkerLost):
            self._heard(self._call("discard", timeout=60.0))

    def replace(self) -> None:
        """The actor died: a new one, placed when next needed; or :class:`WorkerLost` when this
        worker has been replaced too often or the cluster has no CPU free for it."""
        import ray

        self._kill()
        if self.replaced >= self.replacements:
            raise WorkerLost(f"worker {self.number}: lost {self.replaced + 1} times, taken out of the pool")
        free = 1.0
        with contextlib.suppress(Exception):  # the cluster's view; the placement's timeout decides otherwise
            free = float(ray.available_resources().get("CPU", 0.0))
        if free < 1.0:
            raise WorkerLost(f"worker {self.number}: no CPU free on the nodes that remain, taken out of the pool")
        self.replaced += 1

    def close(self) -> None:
        """At the end of the run: the actor's last statistics, its temporary folder removed."""
        if self.actor is None:
            return
        with contextlib.suppress(WorkerLost):
            self._heard(self._call("close", timeout=60.0))
        self._kill()


def _ray_running() -> bool:
    try:
        import ray
    except ImportError:
        return False
    return bool(ray.is_initialized())


def _ray_pool(
    address: str | None,
    root: Path,
    token: str,
    first: int,
    workers: int,
    kind: str,
    trials: int | None,
    max_attempts: int,
    reading: str,
    place_timeout_s: float = PLACE_TIMEOUT_S,
    node_local: bool = False,
) -> list[_RayWorker]:
    """``workers`` actors on a Ray cluster (``address``) or a local Ray (None, ``workers`` CPUs).
    An actor whose node sees ``root`` with this run's ``token`` in it (a local Ray, or a shared
    ``--out``) keeps its data there; any other keeps it in a temporary folder on its node, and
    its participants' trial files are copied home (:meth:`_RayWorker.bring_home`); with
    ``node_local`` every actor does so (a server's SQLite database on a shared filesystem is slow)."""
    try:
        import ray
    except ImportError:
        raise ComanipError("--ray needs Ray: pip install 'comanip[ray]'") from None
    if not ray.is_initialized():
        if address is not None and address.startswith("ray://"):
            import importlib.util

            if importlib.util.find_spec("grpc") is None:  # Ray Client's transport: ray[client]
                raise ComanipError(f"--ray {address} is Ray Client, which needs grpcio: pip install 'comanip[ray]'")
        ray.init(
            address=address,
            num_cpus=None if address else workers,
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )

    @ray.remote(num_cpus=1, max_restarts=0)
    class WorkerActor:
        def __init__(self, root: str, token: str, name: str, number: int) -> None:
            here, marker = Path(root), Path(root) / OUT_MARKER
            shared = not node_local and marker.is_file() and marker.read_text().strip() == token
            self.temp = None if shared else Path(tempfile.mkdtemp(prefix="comanip-ray-worker-"))
            self.worker = _Worker(
                here if self.temp is None else self.temp, number, kind, trials, max_attempts, reading, name=name
            )

        def ready(self) -> dict[str, Any]:
            return {"shared": self.temp is None, "node": ray.get_runtime_context().get_node_id()}

        def run(self, seed: int, index: int) -> dict[str, Any]:
            return self.worker.run(VirtualParticipant(seed, index))

        def read(self, path: str) -> bytes:
            target = (self.worker.root / path).resolve()
            if not target.is_relative_to(self.worker.root.resolve()):
                raise ValueError(f"{path} is not a trial file of this worker")
            return target.read_bytes()

        def discard(self) -> dict[str, Any]:
            self.worker.discard()
            return {"start_s": self.worker.start_s, "busy_s": self.worker.busy_s}

        def close(self) -> dict[str, Any]:
            stats = self.discard()
            if self.temp is not None:  # the trial files went home with their records
                shutil.rmtree(self.temp, ignore_errors=True)
            return stats

    def make(number: int) -> Any:
        return lambda name: WorkerActor.remote(str(root), token, name, number)  # type: ignore[attr-defined]

    return [_RayWorker(make(first + w), first + w, place_timeout_s=place_timeout_s) for w in range(workers)]


# A participant whose session fails is given to another worker (its server fresh) this many times
# in all before the run gives up on it (a resumable run: --resume). A lost worker costs no try.
TRIES = 2
RECORDS = "participants"


class Events:
    """What :func:`dispatch` reports as it goes (the progress display's input); does nothing."""

    def started(self, index: int, worker: int) -> None: ...

    def finished(self, index: int, worker: int, seconds: float) -> None: ...

    def failed(self, index: int, worker: int, error: str, again: bool) -> None: ...

    def lost(self, worker: int, error: str, index: int | None) -> None: ...


def dispatch(
    indices: Sequence[int],
    workers: Sequence[Any],
    run: Any,
    save: Any,
    tries: int = TRIES,
    events: Events | None = None,
) -> dict[int, str]:
    """Hand the participants ``indices`` to the workers as each becomes free (not split up
    front): ``run(worker, index)`` runs one and returns its record, ``save(record)`` keeps it.

    - A participant whose run raises goes back to the queue for any worker, up to ``tries`` runs
      in all, and that worker's ``discard()`` gives it a fresh server.
    - A worker that is lost (:class:`WorkerLost`: its actor or node died) puts its participant
      back without a try counted; ``replace()`` gives it a new actor, or it leaves the pool
      (``replace()`` raises :class:`WorkerLost` too), and the others go on with the queue.

    Returns the errors of the participants that failed every try, and of those left when no
    worker remained (index -> error)."""
    events = events or Events()
    pending = list(indices)[::-1]  # popped from the end: in order
    failures: dict[int, list[str]] = {}
    gone: list[str] = []
    cond = threading.Condition()
    running = [0]

    def take() -> int | None:
        with cond:
            while True:
                if pending:
                    running[0] += 1
                    return pending.pop()
                if running[0] == 0:
                    return None
                cond.wait()  # a participant in flight may come back to the queue

    def settle(back: int | None = None) -> None:
        with cond:
            running[0] -= 1
            if back is not None:
                pending.append(back)
            cond.notify_all()

    def loop(worker: Any) -> None:
        while (i := take()) is not None:
            events.started(i, worker.number)
            t0 = time.perf_counter()
            try:
                record = run(worker, i)
            except WorkerLost as exc:
                events.lost(worker.number, str(exc), i)
                try:
                    worker.replace()
                except WorkerLost as out:
                    with cond:
                        gone.append(str(out))
                    events.lost(worker.number, str(out), None)
                    settle(back=i)
                    return
                settle(back=i)
                continue
            except Exception as exc:  # a session that failed: another worker tries it again
                worker.discard()
                with cond:
                    errors = failures.setdefault(i, [])
                    errors.append(f"{type(exc).__name__}: {exc}")
                    again = len(errors) < tries
                events.failed(i, worker.number, errors[-1], again)
                settle(back=i if again else None)
                continue
            with cond:
                failures.pop(i, None)
                save(record)
            events.finished(i, worker.number, time.perf_counter() - t0)
            settle()

    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, len(workers))) as pool:
        for f in [pool.submit(loop, w) for w in workers]:
            f.result()
    result = {i: errors[-1] for i, errors in failures.items()}
    for i in pending:  # no worker left to run them
        result[i] = "no worker left to run it (" + "; ".join(gone) + ")"
    return result


def _clock(seconds: float) -> str:
    s = round(seconds)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class Progress(Events):
    """The run's progress on ``stream`` (stderr by default): participants done, running, retried
    and failed, the time and about how long is left; a bar redrawn in place on a terminal, a line
    per finished, failed or lost participant otherwise (a log); with ``show`` false, nothing.
    ``lost`` keeps every lost worker's message either way (the result's ``workers_lost``)."""

    def __init__(
        self, total: int, done: int = 0, stream: Any = None, clock: Any = time.monotonic, *, show: bool = True
    ) -> None:
        self.show = show
        self.lost_messages: list[str] = []
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.total, self.done, self.before = total, done, done
        self.running = self.retried = self.gave_up = 0
        self.clock, self.t0 = clock, clock()
        self.lock = threading.Lock()

    def status(self) -> str:
        elapsed = self.clock() - self.t0
        new, left = self.done - self.before, self.total - self.done - self.gave_up
        eta = f", about {_clock(elapsed / new * left)} left" if new and left else ""
        return (
            f"{self.done}/{self.total} done, {self.running} running, {self.retried} retried, {self.gave_up} failed; "
            f"{_clock(elapsed)}{eta}"
        )

    def _say(self, line: str | None = None) -> None:
        if not self.show:
            return
        if self.tty:
            filled = round(24 * self.done / max(1, self.total))
            if line:
                self.stream.write(f"\r\x1b[K{line}\n")
            self.stream.write(f"\r\x1b[Kvirtual study [{'#' * filled}{'.' * (24 - filled)}] {self.status()}")
        elif line:
            self.stream.write(f"{line} ({self.status()})\n")
        self.stream.flush()

    def started(self, index: int, worker: int) -> None:
        with self.lock:
            self.running += 1
            self._say()

    def finished(self, index: int, worker: int, seconds: float) -> None:
        with self.lock:
            self.running -= 1
            self.done += 1
            self._say(f"participant {index} done on worker {worker} in {_clock(seconds)}")

    def failed(self, index: int, worker: int, error: str, again: bool) -> None:
        with self.lock:
            self.running -= 1
            if again:
                self.retried += 1
            else:
                self.gave_up += 1
            what = "will run again" if again else "failed every try"
            self._say(f"participant {index} failed on worker {worker}, {what}: {error[:200]}")

    def lost(self, worker: int, error: str, index: int | None) -> None:
        with self.lock:
            self.lost_messages.append(error)
            if index is not None:
                self.running -= 1
            back = f" (participant {index} back in the queue, no try lost)" if index is not None else ""
            self._say(f"{error[:300]}{back}")

    def close(self) -> None:
        if self.show and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _manifest(
    study: str, participants: int, seed: int, trials: int | None, max_attempts: int, reading: str = "primary"
) -> dict[str, Any]:
    return {
        "study": study,
        "seed": seed,
        "trials": trials,
        "max_attempts": max_attempts,
        "reading": reading,
        "participants": participants,
        "version": 1,
    }


def _read_records(root: Path, manifest: dict[str, Any]) -> dict[int, dict[str, Any]]:
    """The participants a run in ``root`` already finished (``--resume``); its settings must be
    this run's, the number of participants aside."""
    path = root / "manifest.json"
    if not path.exists():
        raise ComanipError(f"--resume {root}: no manifest.json there (not a virtual study's directory)")
    before = json.loads(path.read_text())
    before.setdefault("reading", "primary")  # a run from before the readings existed
    for key in ("study", "seed", "trials", "max_attempts", "reading", "version"):
        if before.get(key) != manifest.get(key):
            raise ComanipError(
                f"--resume {root}: that run's {key} was {before.get(key)!r}, this one's is {manifest.get(key)!r}"
            )
    records = {}
    for f in sorted((root / RECORDS).glob("*.json")):
        record = json.loads(f.read_text())
        records[int(record["index"])] = record
    return records


def _save_record(root: Path, record: dict[str, Any]) -> None:
    folder = root / RECORDS
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f".{record['index']:05d}.json.tmp"
    tmp.write_text(json.dumps(record, default=str))
    os.replace(tmp, folder / f"{record['index']:05d}.json")


def run_virtual_study(
    participants: int = 16,
    seed: int = 1,
    workers: int = 2,
    *,
    study: str = "hri",
    out: str | Path | None = None,
    reference: str | Path | None = None,
    trials: int | None = None,
    max_attempts: int = MAX_ATTEMPTS,
    resume: str | Path | None = None,
    ray: str | None = None,
    reading: str = "primary",
    progress: bool = False,
    place_timeout_s: float = PLACE_TIMEOUT_S,
    node_local: bool = False,
) -> dict[str, Any]:
    """The virtual study; for ``hhi`` the participants are dyads, and ``reference.toml`` (their
    blind and sighted summaries) is written for an ``hri`` run's ``reference``. ``trials``: a
    pilot with fewer trials (:func:`study_toml`); the paper's design by default. ``max_attempts``:
    the attempts at each scheduled trial. ``resume``: the directory of an earlier run with the
    same settings; the participants it finished are kept and only the others run. ``ray``: run
    the workers as Ray actors, on the cluster at that address, or on a local Ray for ``"local"``
    (``workers`` actors, one CPU each); the results are pooled here as without Ray. ``reading``:
    how the simulated participants read each controller's operating instructions, the study
    file's ``simulated`` reading (``primary``) or its second plausible one (``alternative``: the
    sensitivity run, whose findings are to be reported beside the primary's). ``progress``: show
    the run's progress on stderr (:class:`Progress`). ``place_timeout_s``: how long Ray may take
    to place a worker's actor before that worker leaves the pool. ``node_local``: every Ray actor
    keeps its servers' data on its own node and its participants' trial files are copied into
    ``OUT``, even where it sees ``OUT`` itself.

    Participants go to the workers as each becomes free; each is enrolled at its own index, so
    its schedule, its trials' seeds and its person follow from (seed, index) alone: the same
    seed gives the same results whatever the number of workers, and a resumed run the same as
    one that was never interrupted. Each finished participant is kept in ``participants/`` at
    once; one whose session fails is run again by another worker on a fresh server; one whose
    worker is lost (its Ray node died) is run again without a try counted (:func:`dispatch`).
    Every record's trial files are in ``OUT`` (``trial_path``, relative to it), whichever node
    recorded them."""
    if node_local and ray is None:
        raise ComanipError("--node-local is for --ray: without it the workers' data is in --out already")
    if participants < 1 or workers < 1:
        raise ComanipError("--participants and --workers must be at least 1")
    if trials is not None and trials < 1:
        raise ComanipError("--trials must be at least 1")
    if max_attempts < 1:
        raise ComanipError("--max-attempts must be at least 1")
    if study not in ("hri", "hhi"):
        raise ComanipError(f"unknown virtual study {study!r}; expected hri or hhi")
    t0 = time.perf_counter()
    # Resolved before anything starts: the servers and Ray's actors run elsewhere than here.
    root = (
        Path(resume)
        if resume is not None
        else Path(out)
        if out is not None
        else Path(tempfile.mkdtemp(prefix="comanip-virtual-"))
    ).resolve()
    if reading not in READINGS:
        raise ComanipError(f"unknown --reading {reading!r}; expected one of: {', '.join(READINGS)}")
    manifest = _manifest(study, participants, seed, trials, max_attempts, reading)
    records = _read_records(root, manifest) if resume is not None else {}
    if resume is None and (root / "manifest.json").exists():
        raise ComanipError(f"{root} holds a virtual study already: --resume {root} to go on with it, or another --out")
    root.mkdir(parents=True, exist_ok=True)
    (root / "manifest.json").write_text(json.dumps(manifest))
    reused = sorted(i for i in records if i < participants)
    todo = [i for i in range(participants) if i not in records]
    # New workers' directories never reuse an earlier run's (its databases hold its enrolments).
    used = [int(m.group(1)) for d in root.glob("worker-*") if (m := re.match(r"worker-(\d+)", d.name))]
    first = max(used) + 1 if used else 0
    count = min(workers, max(1, len(todo)))
    ray_here = ray is not None and not _ray_running()
    if ray is not None:
        token = uuid.uuid4().hex
        (root / OUT_MARKER).write_text(token)
        pool: list[Any] = _ray_pool(
            None if ray == "local" else ray,
            root,
            token,
            first,
            count,
            study,
            trials,
            max_attempts,
            reading,
            place_timeout_s=place_timeout_s,
            node_local=node_local,
        )
    else:
        pool = [_Worker(root, first + w, study, trials, max_attempts, reading) for w in range(count)]
    shown = Progress(participants, len(reused), show=progress)

    def run(worker: Any, index: int) -> dict[str, Any]:
        record = dict(worker.run(VirtualParticipant(seed, index)))
        worker.bring_home(record, root)
        for r in record["rows"]:  # the report reads them: the copies here, not the node's
            r["trial_file"] = str(root / r["trial_path"]) if r.get("trial_path") else None
        missing = [f for f in record.get("files", {}) if not (root / f).is_file()]
        if missing:
            raise RuntimeError(f"{len(missing)} trial file(s) not in {root}, e.g. {missing[0]}")
        return record

    def save(record: dict[str, Any]) -> None:
        _save_record(root, record)
        records[int(record["index"])] = record

    try:
        failed = dispatch(todo, pool, run, save, events=shown)
    finally:
        for w in pool:
            w.close()
        shown.close()
        if ray_here:
            import ray as ray_module

            ray_module.shutdown()
    if failed:
        detail = "; ".join(f"participant {i}: {e}" for i, e in sorted(failed.items()))
        raise ComanipError(
            f"{len(failed)} participant(s) failed {TRIES} times ({detail}); the others are kept: --resume {root} runs "
            "the rest"
        )
    sessions_done = time.perf_counter() - t0
    results = [records[i] for i in range(participants)]
    rows = [r for res in results for r in res["rows"]]
    surveys = [
        {**s, "label": s.get("label") or "HHI"} for res in results for s in res["surveys"]
    ]  # a dyad study's survey has no controller label
    labels = results[0]["labels"]
    t_report = time.perf_counter()
    refs = study_analysis.references(reference)
    analysis = {"study": STUDY_KEY, "trials": rows, **study_analysis.tables(rows, surveys, refs, labels=labels)}
    written_reference = None
    if study == "hhi":
        written_reference = root / "reference.toml"
        written_reference.write_text(
            study_analysis.reference_toml(
                rows, f"virtual human-human study: {participants} simulated dyads (seed {seed})"
            )
        )
    all_attempts = [a for res in results for a in res["attempts"]]
    # Every session ran to its end, so each scheduled trial never completed was excluded (its
    # attempts reached the study's limit).
    summary = outcome_summary(all_attempts, rows, excluded=never_completed_slots(all_attempts))
    found = findings(analysis, summary, labels, refs)
    report = write_report(
        {**analysis, "outcomes": summary, "findings": found},
        root / "report",
        title=f"Virtual study: {participants} simulated participants (seed {seed})",
    )
    report_s = time.perf_counter() - t_report
    survey_means = {
        labels.get(s_label, s_label): {row["item"]: row[s_label]["mean"] for row in analysis["surveys"]}
        for s_label in analysis["survey_labels"]
    }
    wall = time.perf_counter() - t0
    return {
        "study": study,
        "participants": participants,
        "seed": seed,
        "workers": len(pool),
        "ray": ray,
        "workers_lost": shown.lost_messages,
        "resumed": reused,
        "trials": trials,
        "max_attempts": max_attempts,
        "reading": reading,
        "instructions": _readings(study, reading),
        "machine": {"cpus": os.cpu_count()},
        "per_controller": summary,
        "findings": found,
        "learned": {res["participant"]["participant"]: res["participant"].get("learned", {}) for res in results},
        "competency": competency_summary([res["participant"].get("competency") or {} for res in results], labels),
        "survey_means": survey_means,
        "survey_model": {
            "what": "a model output, not a measurement: ratings computed from each participant's experience of the "
            "partner (experiments/virtual_study.py)",
            "bases": BASES,
            "weights": SURVEY_WEIGHTS,
            "scale": SURVEY_SCALE,
            "leniency_std": LENIENCY_STD,
            "answer_noise_std": ANSWER_NOISE_STD,
        },
        "trials_run": sum(res["participant"]["trials"] for res in results),
        "time_s": {
            "total": wall,
            "sessions": sessions_done,
            "report": report_s,
            "server_start_mean": float(np.mean([s for w in pool for s in w.start_s]))
            if any(w.start_s for w in pool)
            else None,
            "per_worker_sessions": [w.busy_s for w in pool],
            "per_participant": [res["seconds"] for res in results],
        },
        "report": report["html"],
        "reference": str(written_reference) if written_reference else None,
        "out": str(root),
    }


# The paper's stated findings (sections "Discussion" and "Conclusion"), as tests on the virtual
# study's tables. Each says what the paper found; "reproduced" is whether the virtual study finds
# the same in every check (False as soon as one check fails; None while some cannot be judged,
# with the reason and how many could).
ALPHA = 0.05


def _sig(analysis: dict[str, Any], task: str, metric: str, a: str, b: str) -> dict[str, Any] | None:
    for row in analysis.get("significance", []):
        if row["task"] == task and row["metric"] == metric and {row["a"], row["b"]} == {a, b}:
            return row
    return None


def findings(
    analysis: dict[str, Any], summary: dict[str, Any], labels: dict[str, str], refs: Mapping[str, Any] | None = None
) -> list[dict[str, Any]]:
    """For each of the paper's findings: whether the virtual study reproduces it, with the numbers.
    ``refs``: the human-human reference values (:func:`server.analysis.study.references`), read
    where this run has no dyads of its own (the 90 % measure of blind dyads)."""
    controllers = [c for c in ("evic", "nnpc") if c in summary]
    out: list[dict[str, Any]] = []

    def add(
        finding: str, source: str, checks: list[tuple[bool | None, dict[str, Any]]], why_none: str | None = None
    ) -> None:
        # Each finding holds for all its checks: one check that fails refutes it, even where
        # others cannot be judged (a group without completed trials); it is reproduced only when
        # every check can be judged and holds. ``why_none``: the reason when none can be judged.
        known = [ok for ok, _ in checks if ok is not None]
        reproduced = False if not all(known) else None if len(known) < len(checks) else True
        entry: dict[str, Any] = {
            "finding": finding,
            "source": source,
            "reproduced": reproduced,
            "checks_judged": len(known),
            "checks_held": sum(known),
            "checks_total": len(checks),
        }
        if not known and why_none:
            entry["why"] = why_none
        elif len(known) < len(checks):
            entry["why"] = (
                f"{len(checks) - len(known)} of {len(checks)} checks cannot be judged (a group with too few completed "
                "trials, or no p-value)"
            )
        out.append({**entry, "checks": [{"holds": ok, **numbers} for ok, numbers in checks]})

    if len(controllers) == 2:
        checks = []
        for task in study_analysis.TASKS:
            for metric in ("completion_time_s", "mje", "mtm"):
                e, n = summary["evic"][task].get(metric), summary["nnpc"][task].get(metric)
                checks.append(
                    (None if e is None or n is None else n < e, {"task": task, "metric": metric, "evic": e, "nnpc": n})
                )
        add(
            "NNPC outperformed EVIC in all metrics considered (lower completion time, MJE and MTM)",
            "Conclusion",
            checks,
        )
        checks = []
        for task in study_analysis.TASKS:
            row = _sig(analysis, task, "mtm", "evic", "nnpc")
            e, n = summary["evic"][task].get("mtm"), summary["nnpc"][task].get("mtm")
            ok = None if row is None or row.get("p") is None or e is None or n is None else (n < e and row["p"] < ALPHA)
            checks.append(
                (ok, {"task": task, "evic_mtm": e, "nnpc_mtm": n, "p": None if row is None else row.get("p")})
            )
        add("NNPC's partners experienced less force: lower MTM than EVIC, significantly", "Discussion", checks)
        checks = []
        for task in study_analysis.TASKS:
            for metric, should_differ in (("mtm", True), ("mje", False), ("completion_time_s", False)):
                row = _sig(analysis, task, metric, "evic", "nnpc")
                p = None if row is None else row.get("p")
                checks.append(
                    (
                        None if p is None else (p < ALPHA) == should_differ,
                        {
                            "task": task,
                            "metric": metric,
                            "p": p,
                            "paper": "different" if should_differ else "not different",
                        },
                    )
                )
        add(
            "EVIC and NNPC were statistically different only in MTM (not in MJE or completion time)",
            "Discussion",
            checks,
        )
    for reference in ("hhi_blind", "hhi_sighted"):
        checks = []
        for c in controllers:
            for task in study_analysis.TASKS:
                row = _sig(analysis, task, "completion_time_s", c, reference)
                p = None if row is None else row.get("p")
                checks.append((None if p is None else p >= ALPHA, {"controller": c, "task": task, "p": p}))
        if reference == "hhi_blind":
            add(
                "Both controllers were not statistically distinguishable from blind human-human dyads in completion "
                "time",
                "Discussion, Conclusion",
                checks,
            )
        checks = []
        for c in controllers:
            for task in study_analysis.TASKS:
                for metric in ("mje", "mtm"):
                    row = _sig(analysis, task, metric, c, reference)
                    p = None if row is None else row.get("p")
                    checks.append(
                        (None if p is None else p < ALPHA, {"controller": c, "task": task, "metric": metric, "p": p})
                    )
        name = "blind" if reference == "hhi_blind" else "sighted"
        if checks:
            why = (
                "no sighted human-human reference: run `comanip virtual-study --study hhi` and pass its reference.toml"
                if reference == "hhi_sighted"
                else None
            )
            add(
                f"Both controllers differed statistically from {name} human-human dyads in MJE and MTM",
                "Discussion",
                checks,
                why,
            )
    if controllers:
        checks = []
        for c in controllers:
            for task in study_analysis.TASKS:
                after = summary[c][task].get("after_90_s")
                blind = summary.get("blind", {}).get(task, {}).get("after_90_s")
                source = "this run"
                if blind is None:
                    blind = ((refs or {}).get("blind", {}).get(task, {}).get("after_90_s") or {}).get("mean")
                    source = "reference"
                numbers = {
                    "controller": c,
                    "task": task,
                    "after_90_s": after,
                    "hhi_blind_after_90_s": blind,
                    "hhi_blind_from": source if blind is not None else None,
                }
                checks.append((None if after is None or blind is None else after > blind, numbers))
        # (Each check carries the controller's after_90_s, also when there is no blind one.)
        why = (
            "no blind human-human 90 % measure: no dyads in this run and none in the reference (the paper withholds "
            "its own; run `comanip virtual-study --study hhi` and pass its reference.toml)"
        )
        add(
            "The controllers are not suited to fine adjustments: the last 10 % takes them longer than blind dyads",
            "Discussion (Fig. fine)",
            checks,
            why,
        )
    surveys = {row["item"]: row for row in analysis.get("surveys", [])}
    by_controller = {v: k for k, v in labels.items()}
    la, lb = by_controller.get("evic"), by_controller.get("nnpc")
    if la and lb and surveys:
        paper = {
            "good_force_amount": ("evic", 3.44, 2.81),
            "helpful": (None, 3.88, 3.88),
            "predictable": ("evic", 3.63, 3.5),
            "fast_enough": ("nnpc", 3.38, 3.63),
            "too_slow": ("nnpc", 3.31, 2.94),
        }
        checks = []
        for item, (better, evic_paper, nnpc_paper) in paper.items():
            row = surveys.get(item)
            if row is None or better is None:
                continue
            e, n = (row.get(la) or {}).get("mean"), (row.get(lb) or {}).get("mean")
            lower_is_better = item == "too_slow"
            wins = (
                None
                if e is None or n is None
                else ((e > n) != lower_is_better if better == "evic" else (n > e) != lower_is_better)
            )
            checks.append(
                (wins, {"item": item, "evic": e, "nnpc": n, "paper_evic": evic_paper, "paper_nnpc": nnpc_paper})
            )
        add(
            "Participants preferred EVIC on force, predictability; NNPC on speed (a model output: the survey is "
            "simulated)",
            "Qualitative results, Discussion",
            checks,
        )
    return out
