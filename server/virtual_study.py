"""``comanip virtual-study``: simulated participants run the whole protocol through the REST API.

Each worker is a real ``comanip serve`` (its own data directory, SQLite database and supervised
sim control process); a virtual operator drives it exactly as a script would: enrol, consent,
demographics, competency practice on both controllers, both blocks (every scheduled trial, run
again when it aborts, up to the study's ``max_attempts_per_trial``), both surveys answered from
the participant's link, debrief. The workers run in parallel (``--workers``); their analysed
trials and surveys are then pooled into one analysis and one report.

The participants: each has human-model parameters drawn from its seed
(:class:`control.humans.params.ParticipantParams`), passed with every trial, and a survey model.

**The survey model.** After a block the participant rates each statement from what it
experienced with that controller, as standardised deviations from a human partner:

* ``slow``: the mean completion time of its completed trials, ``(t_c - 8 s) / 3 s``;
* ``fail``: the share of its attempts that did not complete, over 0.3;
* ``force``: the mean force the board pulled with (``avg_force``), ``(F - 12 N) / 6 N``;
* ``confusion``: the leader's corrections per trial (times it saw the board go the wrong way and
  pushed back), ``(c - 1) / 1``;
* ``jerk``: the mean deviation from the minimum-jerk movement (``mje_mean``), ``(e - 0.05) / 0.05``.

A rating is ``round(base + leniency + sum_k w_k z_k + noise)`` clipped to 1..5, with the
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
from pathlib import Path
from typing import Any

import numpy as np

from control.errors import ComanipError
from control.humans.params import ParticipantParams
from server.analysis import study as study_analysis
from server.analysis.report import write_report
from server.client import ComanipClient
from server.localserver import LocalServer
from server.protocol.bundled import bundled_toml

PASSWORD = "virtual-study-operator"
STUDY_KEY = "virtual"
MAX_ATTEMPTS = 2
TRIAL_TIMEOUT_S = 25.0
BASES = {"too_slow": 3.0, "confusing": 3.0, "safe": 4.3}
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


def study_toml(kind: str, trial_timeout_s: float = TRIAL_TIMEOUT_S) -> str:
    """The paper's study definition as bundled, with a cap on repeats and a trial timeout (a
    virtual participant whose trials keep failing must not stall the study: the paper's dyads
    took about 7 s a trial, so a simulated trial not done in 25 s has failed)."""
    raw = bundled_toml("studies", kind, "study")
    for task_type in raw.get("task_types", []):
        task_type["timeout_s"] = trial_timeout_s
    lines = [f"{k} = {_toml_value(v)}" for k, v in raw.items() if not isinstance(v, (dict, list))]
    if kind == "hri":
        lines.append(f"max_attempts_per_trial = {MAX_ATTEMPTS}")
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
        self.leniency = float(self.rng.normal(0.0, 0.4))

    def model(self) -> dict[str, float | str]:
        return {k: v for k, v in self.params.__dict__.items() if isinstance(v, (int, float, str))}

    def demographics(self) -> dict[str, Any]:
        return {
            "age": int(self.rng.integers(18, 24)),
            "gender": str(self.rng.choice(["female", "male"], p=[0.25, 0.75])),
            "handedness": self.params.handedness,
            "field_of_study": str(self.rng.choice(DEMOGRAPHIC_FIELDS)),
            "robot_familiarity": int(self.rng.integers(1, 4)),
        }

    def experience(self, attempts: list[dict[str, Any]]) -> dict[str, float]:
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

    def answers(self, items: list[str], attempts: list[dict[str, Any]]) -> dict[str, int]:
        z = self.experience(attempts)
        out = {}
        for item in items:
            score = BASES.get(item, 3.5) + self.leniency + sum(w * z[k] for k, w in SURVEY_WEIGHTS.get(item, {}).items()) + self.rng.normal(0.0, 0.5)
            out[item] = int(min(5, max(1, round(score))))
        return out


def run_participant(api: ComanipClient, study: str, vp: VirtualParticipant) -> dict[str, Any]:
    """One participant's (or dyad's) whole session through the REST API; returns what happened."""
    p = api.enrol(study)
    people = p["dyad"] or [p]
    for member in people:
        api.consent(member["id"], "virtual-1")
    for member in people:
        api.demographics(member["id"], **vp.demographics())
    sid = p["session_id"]
    schedule = api.session(sid)["schedule"]
    # The survey's respondent: the participant, or the dyad's leader (coin flip at enrolment).
    respondent = people[1] if schedule.get("leader") == "participant_2" else people[0]
    token = api.link(respondent["id"])
    model = vp.model()
    trials = 0
    while True:
        s = api.session(sid)
        state = s["state"]
        if state.startswith("competency_"):
            t = api.start_trial(sid, task="translation", direction="left", participant_model=model)
            api.wait_trial(t["id"], timeout_s=900)
            trials += 1
            api.advance(sid, s["next"])
        elif state.startswith("block_"):
            while not api.session(sid)["can_advance"]:
                t = api.start_trial(sid, participant_model=model)
                api.wait_trial(t["id"], timeout_s=900)
                trials += 1
            api.advance(sid, api.session(sid)["next"])
        elif state.startswith("survey_"):
            index = int(state[-1])
            form = api.participant_survey(token)
            block = [t for t in s["trials"] if t.get("block") == index]
            attempts = [a for t in block for a in t["attempts"]]
            api.participant_submit(token, index, vp.answers([i["id"] for i in form["instrument"]["items"]], attempts))
        elif state == "complete":
            return {"participant": p["code"], "trials": trials}
        elif s["next"] is not None:
            api.advance(sid, s["next"])
        else:
            raise ComanipError(f"session {sid} is stuck in {state!r}: {s['waiting_for']}")


def _worker(root: Path, kind: str, participants: list[VirtualParticipant]) -> dict[str, Any]:
    t0 = time.perf_counter()
    server = LocalServer(root, password=PASSWORD, realtime=False, viser=False, studies={STUDY_KEY: study_toml(kind)})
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


def run_virtual_study(participants: int = 16, seed: int = 1, workers: int = 2, *, study: str = "hri", out: str | Path | None = None, reference: str | Path | None = None) -> dict[str, Any]:
    """The virtual study; for ``hhi`` the participants are dyads, and ``reference.toml`` (their
    blind and sighted summaries) is written for an ``hri`` run's ``reference``."""
    if participants < 1 or workers < 1:
        raise ComanipError("--participants and --workers must be at least 1")
    if study not in ("hri", "hhi"):
        raise ComanipError(f"unknown virtual study {study!r}; expected hri or hhi")
    t0 = time.perf_counter()
    root = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="comanip-virtual-"))
    root.mkdir(parents=True, exist_ok=True)
    people = [VirtualParticipant(seed, i) for i in range(participants)]
    shares = [people[w::workers] for w in range(min(workers, participants))]
    with concurrent.futures.ThreadPoolExecutor(max_workers=len(shares)) as pool:
        results = list(pool.map(lambda args: _worker(root / f"worker-{args[0]}", study, args[1]), enumerate(shares)))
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
    report = write_report(analysis, root / "report", title=f"Virtual study: {participants} simulated participants (seed {seed})")
    report_s = time.perf_counter() - t_report
    attempts = [a for res in results for a in res["attempts"] if a.get("schedule_index", 0) >= 0]
    summary: dict[str, Any] = {}

    def condition_of(a: dict[str, Any]) -> str:
        return str(a["condition"])

    for controller in sorted({condition_of(a) for a in attempts}):
        summary[controller] = {}
        for task in study_analysis.TASKS:
            mine = [a for a in attempts if condition_of(a) == controller and (a.get("simulated_as") or a["task"]) == task]
            analysed = [r for r in rows if r["condition"] == controller and r["task"] == task]

            def mean(key: str, analysed: list[dict[str, Any]] = analysed) -> float | None:
                values = [float(r[key]) for r in analysed if isinstance(r.get(key), (int, float))]
                return float(np.mean(values)) if values else None

            summary[controller][task] = {
                "completion_time_s": mean("completion_time_s"),
                "mje": mean("mje"),
                "mtm": mean("mtm"),
                "analysed_trials": len(analysed),
                "completed": sum(1 for a in mine if a["state"] == "completed"),
                "aborted": sum(1 for a in mine if a["state"] == "aborted"),
            }
    survey_means = {labels.get(s_label, s_label): {row["item"]: row[s_label]["mean"] for row in analysis["surveys"]} for s_label in analysis["survey_labels"]}
    wall = time.perf_counter() - t0
    return {
        "study": study,
        "participants": participants,
        "seed": seed,
        "workers": len(shares),
        "machine": {"cpus": os.cpu_count()},
        "per_controller": summary,
        "survey_means": survey_means,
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
