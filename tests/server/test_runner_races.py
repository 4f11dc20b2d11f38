"""The runner's races: a start before the control process is ready, and an
error that answers another message while a start is awaited.

Reproduced first: a start sent before the worker was configured was refused by it ("start_trial:
configure the worker before starting a trial", a 503); an operator's stop that raced an E-STOP
was answered "stop_trial: no trial is running", which the waiting start took as its own
refusal (a 503) while the worker went on to run that trial with no attempt for it, and every
start after answered 503 "the control process is running trial ..."."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import pytest

from control.runtime import messages as m
from server.runner import RunnerError, SupervisedRunner, TrialRequest

REQUEST = TrialRequest(
    trial_key="hri-P-1-t01-a1", controller="evic", task="translation", direction="left", seed=1, timeout_s=40.0
)


class FakeSupervisor:
    """The worker's answers, scripted: ``wait_for`` returns the first that the waiter takes."""

    def __init__(self, answers: list[Any]) -> None:
        self.answers = answers
        self.process = object()
        self.current_trial = None
        self.configuration = m.Configure(backend="sim", controller="evic", realtime=False, out_dir="/tmp")
        self.sent: list[str] = []

    def start_trial(self, **fields: Any) -> None:
        self.sent.append(fields["trial_id"])

    def wait_for(self, predicate: Any, timeout_s: float) -> Any:
        for event in self.answers:
            if predicate(event):
                return event
        raise TimeoutError


def runner(
    tmp_path: Path, answers: list[Any], *, ready: bool = True, start_timeout_s: float = 60.0
) -> SupervisedRunner:
    r = SupervisedRunner(lambda outcome: None, out_dir=tmp_path, start_timeout_s=start_timeout_s)
    r.supervisor = FakeSupervisor(answers)  # type: ignore[assignment]
    if ready:
        r._ready.set()
    return r


def test_a_start_takes_only_its_own_refusal(tmp_path: Path) -> None:
    stop_refused = m.Error(message="stop_trial: no trial is running", about="stop_trial")
    hold_failed = m.Error(message="hold: rosbridge lost", about="hold")
    started = m.TrialStarted(trial_id=REQUEST.trial_key, path="trial.arrow")
    assert runner(tmp_path, [stop_refused, hold_failed, started]).run_trial(REQUEST) == "trial.arrow"
    own = m.Error(message="start_trial: unknown task", about="start_trial", trial_id=REQUEST.trial_key)
    with pytest.raises(RunnerError, match="refused the trial: start_trial: unknown task"):
        runner(tmp_path, [stop_refused, own, started]).run_trial(REQUEST)
    other = m.Error(message="start_trial: busy", about="start_trial", trial_id="hri-P-2-t01-a1")
    assert runner(tmp_path, [other, started]).run_trial(REQUEST) == "trial.arrow"


def test_a_start_waits_for_the_control_process_to_be_ready(tmp_path: Path) -> None:
    started = m.TrialStarted(trial_id=REQUEST.trial_key, path="trial.arrow")
    late = runner(tmp_path, [started], ready=False)
    threading.Timer(0.2, late._ready.set).start()  # the control process becomes ready meanwhile
    assert late.run_trial(REQUEST) == "trial.arrow"
    never = runner(tmp_path, [started], ready=False, start_timeout_s=0.05)
    with pytest.raises(RunnerError, match="did not become ready within"):
        never.run_trial(REQUEST)
    assert never.supervisor.sent == []  # type: ignore[attr-defined]  # nothing was sent to a worker that was not ready
