"""``comanip virtual-study``: simulated participants run the whole protocol through the REST API.

Each worker is a real ``comanip serve`` (its own data directory, SQLite database and supervised
sim control process); a virtual operator drives it exactly as a script would: enrol, consent,
demographics, competency practice on both controllers, both blocks (every scheduled trial, run
again when it aborts, up to the study's ``max_attempts_per_trial``), both surveys answered from
the participant's link, debrief. The workers run in parallel (``--workers``); their analysed
trials and surveys are then pooled into one analysis and one report.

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
import math
import os
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from control.errors import ComanipError
from control.humans.adaptation import Learner
from control.humans.params import ParticipantParams
from server.analysis import study as study_analysis
from server.analysis.report import write_report
from server.analysis.study import never_completed_slots, outcome_summary
from server.client import ComanipClient
from server.localserver import LocalServer
from server.protocol.bundled import bundled_toml

PASSWORD = "virtual-study-operator"
STUDY_KEY = "virtual"
MAX_ATTEMPTS = 2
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
        return f'"{v}"'
    return repr(v)


def study_toml(kind: str, trial_timeout_s: float = TRIAL_TIMEOUT_S, trials: int | None = None, max_attempts: int = MAX_ATTEMPTS) -> str:
    """The paper's study definition as bundled, with a cap on repeats and a trial timeout (a
    virtual participant whose trials keep failing must not stall the study: the paper's dyads
    took about 7 s a trial, so a simulated trial not done in 25 s has failed). ``trials``: a
    pilot with that many trials of each task type each way (``hri``; the paper: 3) or runs of
    each task in each condition (``hhi``; the paper: 3). ``max_attempts``: the attempts at each
    scheduled trial (``hri``) before it is left as never completed."""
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
    lines = [f"{k} = {_toml_value(v)}" for k, v in raw.items() if not isinstance(v, (dict, list))]
    for k, v in raw.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
    for k, v in raw.items():
        if isinstance(v, list):
            for item in v:
                if kind == "hhi" and k == "tasks" and not item.get("simulated_as"):
                    continue  # the lab simulates the planar tasks only
                lines.append(f"[[{k}]]")
                lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


class VirtualParticipant:
    def __init__(self, seed: int, index: int) -> None:
        self.index = index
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
        self.learner.update(partner_of(spec), str(spec.get("simulated_as") or spec.get("task")), metrics.get("leader_experience"), practice=practice)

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
            values = [float(a["metrics"][key]) for a in done if isinstance(a["metrics"].get(key), (int, float)) and math.isfinite(a["metrics"][key])]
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
            score = BASES.get(item, 3.5) + self.leniency + SURVEY_SCALE * sum(w * z[k] for k, w in SURVEY_WEIGHTS.get(item, {}).items()) + self.rng.normal(0.0, ANSWER_NOISE_STD)
            out[item] = int(min(5, max(1, round(score))))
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
    p = api.enrol(study)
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
    while True:
        s = api.session(sid)
        state = s["state"]
        if state.startswith("competency_"):
            partner = _competency_partner(schedule, state)
            t = api.start_trial(sid, task="translation", direction="left", participant_model=vp.model(partner))
            vp.learn(api.wait_trial(t["id"], timeout_s=900), practice=True)
            trials += 1
            api.advance(sid, s["next"])
        elif state.startswith("block_"):
            while not (s := api.session(sid))["can_advance"]:
                upcoming = _next_trial(s)
                t = api.start_trial(sid, participant_model=vp.model(partner_of(upcoming) if upcoming else None))
                vp.learn(api.wait_trial(t["id"], timeout_s=900), practice=False)
                trials += 1
            api.advance(sid, s["next"])
        elif state.startswith("survey_"):
            index = int(state[-1])
            form = api.participant_survey(token)
            block = [t for t in s["trials"] if t.get("block") == index]
            attempts = [a for t in block for a in t["attempts"]]
            api.participant_submit(token, index, vp.answers([i["id"] for i in form["instrument"]["items"]], attempts))
        elif state == "complete":
            return {"participant": p["code"], "trials": trials, "learned": vp.learner.habits, "learning": vp.learner.history}
        elif s["next"] is not None:
            api.advance(sid, s["next"])
        else:
            raise ComanipError(f"session {sid} is stuck in {state!r}: {s['waiting_for']}")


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


def _worker(root: Path, kind: str, participants: list[VirtualParticipant], trials: int | None = None, max_attempts: int = MAX_ATTEMPTS) -> dict[str, Any]:
    t0 = time.perf_counter()
    server = LocalServer(root, password=PASSWORD, realtime=False, viser=False, studies={STUDY_KEY: study_toml(kind, trials=trials, max_attempts=max_attempts)})
    server.start()
    started = time.perf_counter() - t0
    try:
        api = ComanipClient(server.url)
        api.login("admin", PASSWORD)
        done = [run_participant(api, STUDY_KEY, vp) for vp in participants]
        sessions_s = time.perf_counter() - t0 - started
        analysis = api.request("GET", f"/api/studies/{STUDY_KEY}/statistics")
        attempts = api.export(STUDY_KEY, "trials")
        surveys = api.export(STUDY_KEY, "surveys")
        labels = dict(api.request("GET", f"/api/studies/{STUDY_KEY}")["definition"].get("controllers") or {})
        api.close()
    finally:
        server.stop()
    return {"root": str(root), "participants": done, "rows": analysis["trials"], "attempts": attempts, "surveys": surveys, "labels": labels, "start_s": started, "sessions_s": sessions_s}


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
) -> dict[str, Any]:
    """The virtual study; for ``hhi`` the participants are dyads, and ``reference.toml`` (their
    blind and sighted summaries) is written for an ``hri`` run's ``reference``. ``trials``: a
    pilot with fewer trials (:func:`study_toml`); the paper's design by default. ``max_attempts``:
    the attempts at each scheduled trial."""
    if participants < 1 or workers < 1:
        raise ComanipError("--participants and --workers must be at least 1")
    if trials is not None and trials < 1:
        raise ComanipError("--trials must be at least 1")
    if max_attempts < 1:
        raise ComanipError("--max-attempts must be at least 1")
    if study not in ("hri", "hhi"):
        raise ComanipError(f"unknown virtual study {study!r}; expected hri or hhi")
    t0 = time.perf_counter()
    root = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="comanip-virtual-"))
    root.mkdir(parents=True, exist_ok=True)
    people = [VirtualParticipant(seed, i) for i in range(participants)]
    shares = [people[w::workers] for w in range(min(workers, participants))]
    with concurrent.futures.ThreadPoolExecutor(max_workers=len(shares)) as pool:
        results = list(pool.map(lambda args: _worker(root / f"worker-{args[0]}", study, args[1], trials, max_attempts), enumerate(shares)))
    sessions_done = time.perf_counter() - t0
    rows = [r for res in results for r in res["rows"]]
    surveys = [{**s, "label": s.get("label") or "HHI"} for res in results for s in res["surveys"]]  # a dyad study's survey has no controller label
    labels = results[0]["labels"]
    t_report = time.perf_counter()
    analysis = {"study": STUDY_KEY, "trials": rows, **study_analysis.tables(rows, surveys, study_analysis.references(reference), labels=labels)}
    written_reference = None
    if study == "hhi":
        written_reference = root / "reference.toml"
        written_reference.write_text(study_analysis.reference_toml(rows, f"virtual human-human study: {participants} simulated dyads (seed {seed})"))
    all_attempts = [a for res in results for a in res["attempts"]]
    # Every session ran to its end, so each scheduled trial never completed was excluded (its
    # attempts reached the study's limit).
    summary = outcome_summary(all_attempts, rows, excluded=never_completed_slots(all_attempts))
    found = findings(analysis, summary, labels)
    report = write_report({**analysis, "outcomes": summary, "findings": found}, root / "report", title=f"Virtual study: {participants} simulated participants (seed {seed})")
    report_s = time.perf_counter() - t_report
    survey_means = {labels.get(s_label, s_label): {row["item"]: row[s_label]["mean"] for row in analysis["surveys"]} for s_label in analysis["survey_labels"]}
    wall = time.perf_counter() - t0
    return {
        "study": study,
        "participants": participants,
        "seed": seed,
        "workers": len(shares),
        "trials": trials,
        "max_attempts": max_attempts,
        "machine": {"cpus": os.cpu_count()},
        "per_controller": summary,
        "findings": found,
        "learned": {p["participant"]: p.get("learned", {}) for res in results for p in res["participants"]},
        "survey_means": survey_means,
        "survey_model": {
            "what": "a model output, not a measurement: ratings computed from each participant's experience of the partner (server/virtual_study.py)",
            "bases": BASES,
            "weights": SURVEY_WEIGHTS,
            "scale": SURVEY_SCALE,
            "leniency_std": LENIENCY_STD,
            "answer_noise_std": ANSWER_NOISE_STD,
        },
        "trials_run": sum(p["trials"] for res in results for p in res["participants"]),
        "time_s": {
            "total": wall,
            "sessions": sessions_done,
            "report": report_s,
            "server_start_mean": float(np.mean([r["start_s"] for r in results])),
            "per_worker_sessions": [r["sessions_s"] for r in results],
        },
        "report": report["html"],
        "reference": str(written_reference) if written_reference else None,
        "out": str(root),
    }


# The paper's stated findings (sections "Discussion" and "Conclusion"), as tests on the virtual
# study's tables. Each says what the paper found; "reproduced" is whether the virtual study finds
# the same (None: the virtual study has too few trials to tell, with the reason).
ALPHA = 0.05


def _sig(analysis: dict[str, Any], task: str, metric: str, a: str, b: str) -> dict[str, Any] | None:
    for row in analysis.get("significance", []):
        if row["task"] == task and row["metric"] == metric and {row["a"], row["b"]} == {a, b}:
            return row
    return None


def findings(analysis: dict[str, Any], summary: dict[str, Any], labels: dict[str, str]) -> list[dict[str, Any]]:
    """For each of the paper's findings: whether the virtual study reproduces it, with the numbers."""
    controllers = [c for c in ("evic", "nnpc") if c in summary]
    out: list[dict[str, Any]] = []

    def add(finding: str, source: str, checks: list[tuple[bool | None, dict[str, Any]]]) -> None:
        known = [ok for ok, _ in checks if ok is not None]
        reproduced = None if not known or len(known) < len(checks) else all(known)
        out.append({"finding": finding, "source": source, "reproduced": reproduced, "checks": [{"holds": ok, **numbers} for ok, numbers in checks]})

    if len(controllers) == 2:
        checks = []
        for task in study_analysis.TASKS:
            for metric in ("completion_time_s", "mje", "mtm"):
                e, n = summary["evic"][task].get(metric), summary["nnpc"][task].get(metric)
                checks.append((None if e is None or n is None else n < e, {"task": task, "metric": metric, "evic": e, "nnpc": n}))
        add("NNPC outperformed EVIC in all metrics considered (lower completion time, MJE and MTM)", "Conclusion", checks)
        checks = []
        for task in study_analysis.TASKS:
            row = _sig(analysis, task, "mtm", "evic", "nnpc")
            e, n = summary["evic"][task].get("mtm"), summary["nnpc"][task].get("mtm")
            ok = None if row is None or row.get("p") is None or e is None or n is None else (n < e and row["p"] < ALPHA)
            checks.append((ok, {"task": task, "evic_mtm": e, "nnpc_mtm": n, "p": None if row is None else row.get("p")}))
        add("NNPC's partners experienced less force: lower MTM than EVIC, significantly", "Discussion", checks)
        checks = []
        for task in study_analysis.TASKS:
            for metric, should_differ in (("mtm", True), ("mje", False), ("completion_time_s", False)):
                row = _sig(analysis, task, metric, "evic", "nnpc")
                p = None if row is None else row.get("p")
                checks.append((None if p is None else (p < ALPHA) == should_differ, {"task": task, "metric": metric, "p": p, "paper": "different" if should_differ else "not different"}))
        add("EVIC and NNPC were statistically different only in MTM (not in MJE or completion time)", "Discussion", checks)
    for reference in ("hhi_blind", "hhi_sighted"):
        checks = []
        for c in controllers:
            for task in study_analysis.TASKS:
                row = _sig(analysis, task, "completion_time_s", c, reference)
                p = None if row is None else row.get("p")
                checks.append((None if p is None else p >= ALPHA, {"controller": c, "task": task, "p": p}))
        if reference == "hhi_blind":
            add("Both controllers were not statistically distinguishable from blind human-human dyads in completion time", "Discussion, Conclusion", checks)
        checks = []
        for c in controllers:
            for task in study_analysis.TASKS:
                for metric in ("mje", "mtm"):
                    row = _sig(analysis, task, metric, c, reference)
                    p = None if row is None else row.get("p")
                    checks.append((None if p is None else p < ALPHA, {"controller": c, "task": task, "metric": metric, "p": p}))
        name = "blind" if reference == "hhi_blind" else "sighted"
        if checks and any(ok is not None for ok, _ in checks):
            add(f"Both controllers differed statistically from {name} human-human dyads in MJE and MTM", "Discussion", checks)
        elif reference == "hhi_sighted":
            why = "no sighted human-human reference: run `comanip virtual-study --study hhi` and pass its reference.toml"
            out.append({"finding": "Both controllers differed statistically from sighted human-human dyads in MJE and MTM", "source": "Discussion", "reproduced": None, "why": why})
    if controllers:
        checks = []
        for c in controllers:
            for task in study_analysis.TASKS:
                after = summary[c][task].get("after_90_s")
                blind = summary.get("blind", {}).get(task, {}).get("after_90_s")
                checks.append((None if after is None or blind is None else after > blind, {"controller": c, "task": task, "after_90_s": after, "hhi_blind_after_90_s": blind}))
        if any(ok is not None for ok, _ in checks):
            add("The controllers are not suited to fine adjustments: the last 10 % takes them longer than blind dyads", "Discussion (Fig. fine)", checks)
        else:
            out.append(
                {
                    "finding": "The controllers are not suited to fine adjustments: the last 10 % takes them longer than blind dyads",
                    "source": "Discussion (Fig. fine)",
                    "reproduced": None,
                    "why": "no human-human trials in this run to compare with (the paper's table has no 90 % measure)",
                    "controllers_after_90_s": {c: {t: summary[c][t].get("after_90_s") for t in study_analysis.TASKS} for c in controllers},
                }
            )
    surveys = {row["item"]: row for row in analysis.get("surveys", [])}
    by_controller = {v: k for k, v in labels.items()}
    la, lb = by_controller.get("evic"), by_controller.get("nnpc")
    if la and lb and surveys:
        paper = {"good_force_amount": ("evic", 3.44, 2.81), "helpful": (None, 3.88, 3.88), "predictable": ("evic", 3.63, 3.5), "fast_enough": ("nnpc", 3.38, 3.63), "too_slow": ("nnpc", 3.31, 2.94)}
        checks = []
        for item, (better, evic_paper, nnpc_paper) in paper.items():
            row = surveys.get(item)
            if row is None or better is None:
                continue
            e, n = (row.get(la) or {}).get("mean"), (row.get(lb) or {}).get("mean")
            lower_is_better = item == "too_slow"
            wins = None if e is None or n is None else ((e > n) != lower_is_better if better == "evic" else (n > e) != lower_is_better)
            checks.append((wins, {"item": item, "evic": e, "nnpc": n, "paper_evic": evic_paper, "paper_nnpc": nnpc_paper}))
        add("Participants preferred EVIC on force, predictability; NNPC on speed (a model output: the survey is simulated)", "Qualitative results, Discussion", checks)
    return out
