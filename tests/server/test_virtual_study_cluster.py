"""Virtual studies on a Ray cluster: lost workers, actors that cannot be placed, trial files that
come home, and the progress display. The cheap twins run with a stand-in for Ray; the real
two-node cluster with a node killed mid-run is marked slow."""

from __future__ import annotations

import hashlib
import io
import json
import sys
import threading
import time
import types
from pathlib import Path
from typing import Any

import pytest

from experiments.virtual_study import (
    Events,
    Progress,
    VirtualParticipant,
    WorkerLost,
    _RayWorker,
    dispatch,
)


class Worker:
    """A worker for dispatch: lost on the participants in ``lose_on`` (once each), then replaced
    ``replacements`` times before it leaves the pool."""

    def __init__(self, number: int, lose_on: tuple[int, ...] = (), replacements: int = 1) -> None:
        self.number, self.lose_on, self.replacements = number, set(lose_on), replacements
        self.ran: list[int] = []
        self.replaced = 0

    def discard(self) -> None:
        pass

    def replace(self) -> None:
        if self.replaced >= self.replacements:
            raise WorkerLost(f"worker {self.number}: taken out of the pool")
        self.replaced += 1


class Log(Events):
    def __init__(self) -> None:
        self.events: list[tuple[Any, ...]] = []

    def started(self, index: int, worker: int) -> None:
        self.events.append(("started", index, worker))

    def finished(self, index: int, worker: int, seconds: float) -> None:
        self.events.append(("finished", index, worker))

    def failed(self, index: int, worker: int, error: str, again: bool) -> None:
        self.events.append(("failed", index, worker, again))

    def lost(self, worker: int, error: str, index: int | None) -> None:
        self.events.append(("lost", worker, index))


def _run(slow: dict[int, float] | None = None, fail: dict[int, int] | None = None) -> Any:
    """``run`` for dispatch: participant i takes ``slow[i]`` s; it fails its first ``fail[i]`` runs;
    a worker's ``lose_on`` participants make it lost (its node died) the first time."""
    tried: dict[int, int] = {}
    lock = threading.Lock()

    def run(worker: Worker, index: int) -> dict[str, Any]:
        with lock:
            tried[index] = tried.get(index, 0) + 1
        worker.ran.append(index)
        time.sleep((slow or {}).get(index, 0.002))
        if index in worker.lose_on:
            worker.lose_on.discard(index)
            raise WorkerLost(f"worker {worker.number}: ActorDiedError: the node died")
        if tried[index] <= (fail or {}).get(index, 0):
            raise RuntimeError(f"session {index} went wrong")
        return {"index": index, "worker": worker.number}

    run.tried = tried  # type: ignore[attr-defined]
    return run


def test_a_lost_worker_is_replaced_and_its_participant_runs_again_without_losing_a_try() -> None:
    workers = [Worker(0, lose_on=(1,))]
    saved: list[dict[str, Any]] = []
    log = Log()
    # Participant 1's first run is lost with its worker's node, its second fails on its own: with
    # two tries, only the second counts, so its third run is allowed and completes.
    run = _run(fail={1: 2})
    assert dispatch(range(4), workers, run, saved.append, tries=2, events=log) == {}
    assert sorted(r["index"] for r in saved) == list(range(4))
    assert run.tried[1] == 3
    assert workers[0].replaced == 1  # a new actor for the lost worker
    assert ("lost", 0, 1) in log.events
    assert ("failed", 1, 0, True) in log.events


def test_a_worker_that_cannot_be_replaced_leaves_and_the_others_finish_the_queue() -> None:
    """Worker 1 runs a short participant, finds the queue empty and must not leave while worker 0
    still holds one that may come back: it does come back (worker 0's node dies) and worker 1 runs it."""
    workers = [Worker(0, lose_on=(0,), replacements=0), Worker(1)]
    saved: list[dict[str, Any]] = []
    log = Log()
    run = _run(slow={0: 0.2})
    assert dispatch(range(2), workers, run, saved.append, tries=1, events=log) == {}
    assert sorted(r["index"] for r in saved) == [0, 1]
    assert next(r for r in saved if r["index"] == 0)["worker"] == 1
    assert ("lost", 0, 0) in log.events
    assert ("lost", 0, None) in log.events
    assert run.tried[0] == 2  # with tries=1: the loss cost no try


def test_when_every_worker_is_gone_the_participants_left_are_reported_with_why() -> None:
    workers = [Worker(0, lose_on=(0,), replacements=0)]
    failed = dispatch(range(3), workers, _run(), [].append, tries=2)
    assert set(failed) == {0, 1, 2}
    assert all("no worker left" in e and "taken out of the pool" in e for e in failed.values())


class FakeRay:
    """What _RayWorker uses of Ray: ``get`` of a call's handle gives its result (or raises), ``kill``."""

    class RayError(Exception):
        pass

    class RayTaskError(RayError):
        pass

    class GetTimeoutError(RayError):
        pass

    class ActorDiedError(RayError):
        pass

    def __init__(self, cpus_free: float = 1.0) -> None:
        self.exceptions = types.SimpleNamespace(
            RayError=self.RayError,
            RayTaskError=self.RayTaskError,
            GetTimeoutError=self.GetTimeoutError,
            ActorDiedError=self.ActorDiedError,
        )
        self.killed: list[Any] = []
        self.cpus_free = cpus_free

    def get(self, handle: Any, timeout: float | None = None) -> Any:
        if isinstance(handle, BaseException):
            raise handle
        return handle

    def kill(self, actor: Any, no_restart: bool = True) -> None:
        self.killed.append(actor)

    def available_resources(self) -> dict[str, float]:
        return {"CPU": self.cpus_free}


class Method:
    def __init__(self, fn: Any) -> None:
        self.remote = fn


class Actor:
    """A worker actor on another node: its own folder (``home``), a participant's record naming
    its trial files; ``placed``: False for one Ray never places; ``dies_on``: a participant
    during which its node dies."""

    def __init__(self, ray: FakeRay, home: Path, name: str, placed: bool = True, dies_on: int | None = None) -> None:
        self.home, self.name = home, name
        self.ready = Method(lambda: {"shared": False, "node": f"node-of-{name}"} if placed else ray.GetTimeoutError())
        self.run = Method(self._run)
        self.read = Method(lambda path: (self.home / path).read_bytes())
        self.discard = Method(lambda: {"start_s": [1.5], "busy_s": 2.0})
        self.close = Method(lambda: {"start_s": [1.5], "busy_s": 2.0})
        self.dies_on, self.ray = dies_on, ray

    def _run(self, seed: int, index: int) -> Any:
        if index == self.dies_on:
            return self.ray.ActorDiedError("The actor died unexpectedly before finishing this task.")
        path = f"{self.name}/data/trials/p{index}.arrows"
        (self.home / path).parent.mkdir(parents=True, exist_ok=True)
        data = f"trial of participant {index} (seed {seed})".encode()
        (self.home / path).write_bytes(data)
        return {"index": index, "seed": seed, "files": {path: hashlib.sha256(data).hexdigest()}}


@pytest.fixture
def fake_ray(monkeypatch: pytest.MonkeyPatch) -> FakeRay:
    ray = FakeRay()
    monkeypatch.setitem(sys.modules, "ray", ray)
    monkeypatch.setitem(sys.modules, "ray.exceptions", ray.exceptions)
    return ray


def test_ray_workers_bring_their_trial_files_home_checked_against_their_checksums(
    fake_ray: FakeRay, tmp_path: Path
) -> None:
    node, home = tmp_path / "node", tmp_path / "out"
    workers = [_RayWorker(lambda name: Actor(fake_ray, node, name), n) for n in range(2)]
    saved: list[dict[str, Any]] = []

    def run(worker: Any, index: int) -> dict[str, Any]:
        record = dict(worker.run(VirtualParticipant(9, index)))
        worker.bring_home(record, home)
        return record

    assert dispatch(range(4), workers, run, saved.append) == {}
    for r in saved:
        assert r["seed"] == 9
        assert r["node"].startswith("node-of-worker-")
        for path, checksum in r["files"].items():
            assert hashlib.sha256((home / path).read_bytes()).hexdigest() == checksum
    for w in workers:
        w.close()
    assert workers[0].start_s == [1.5]
    assert workers[0].busy_s == 2.0


def test_a_trial_file_that_comes_home_changed_fails_the_participant_and_leaves_nothing(
    fake_ray: FakeRay, tmp_path: Path
) -> None:
    node, home = tmp_path / "node", tmp_path / "out"
    worker = _RayWorker(lambda name: Actor(fake_ray, node, name), 0)
    record = worker.run(VirtualParticipant(9, 0))
    record["files"]["worker-0/data/trials/second.arrows"] = "0" * 64
    (node / "worker-0/data/trials/second.arrows").write_bytes(b"changed on the way")
    with pytest.raises(RuntimeError, match="another checksum"):
        worker.bring_home(record, home)
    assert not any(p.is_file() for p in home.rglob("*"))  # the first file, already copied, is removed


def test_an_actor_ray_cannot_place_times_out_with_a_message_and_its_worker_leaves(
    fake_ray: FakeRay, tmp_path: Path
) -> None:
    pending = _RayWorker(lambda name: Actor(fake_ray, tmp_path, name, placed=False), 0, place_timeout_s=5)
    placed = _RayWorker(lambda name: Actor(fake_ray, tmp_path, name), 1)
    log = Log()
    saved: list[dict[str, Any]] = []
    fake_ray.cpus_free = 0.0  # the cluster has no CPU for a replacement either
    failed = dispatch(range(3), [pending, placed], lambda w, i: w.run(VirtualParticipant(1, i)), saved.append, 1, log)
    assert failed == {}
    assert sorted(r["index"] for r in saved) == [0, 1, 2]
    lost = [e for e in log.events if e[0] == "lost"]
    assert lost
    assert all(e[1] == 0 for e in lost)
    assert pending.actor is None
    assert fake_ray.killed


def test_an_actor_whose_node_dies_is_replaced_by_a_new_one_under_a_new_name(fake_ray: FakeRay, tmp_path: Path) -> None:
    made: list[str] = []

    def make(name: str) -> Actor:
        made.append(name)
        return Actor(fake_ray, tmp_path, name, dies_on=0 if len(made) == 1 else None)

    worker = _RayWorker(make, 4)
    saved: list[dict[str, Any]] = []
    assert dispatch(range(2), [worker], lambda w, i: w.run(VirtualParticipant(1, i)), saved.append, 1) == {}
    assert made == ["worker-4", "worker-4r1"]  # the new actor's servers never reuse the dead one's folders
    assert sorted(r["index"] for r in saved) == [0, 1]


def test_progress_is_a_log_line_per_participant_off_a_terminal_and_a_bar_on_one() -> None:
    now = [100.0]
    log = io.StringIO()
    shown = Progress(4, done=1, stream=log, clock=lambda: now[0])
    shown.started(1, 0)
    shown.started(2, 1)
    now[0] = 160.0
    shown.finished(1, 0, 60.0)
    shown.failed(2, 1, "RuntimeError: went wrong", again=True)
    shown.lost(1, "worker 1: ActorDiedError: the node died", 3)
    lines = log.getvalue().splitlines()
    assert lines[0] == (
        "participant 1 done on worker 0 in 1:00 (2/4 done, 1 running, 0 retried, 0 failed; 1:00, about 2:00 left)"
    )
    assert lines[1].startswith("participant 2 failed on worker 1, will run again: RuntimeError")
    assert "participant 3 back in the queue, no try lost" in lines[2]

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    term = Terminal()
    bar = Progress(4, stream=term, clock=lambda: now[0])
    bar.started(0, 0)
    bar.finished(0, 0, 5.0)
    bar.close()
    assert "\r\x1b[Kvirtual study [######..................] 1/4 done" in term.getvalue()
    assert term.getvalue().endswith("\n")


@pytest.mark.slow
def test_a_two_node_ray_cluster_survives_losing_a_node_mid_run(tmp_path: Path) -> None:
    """A real cluster: a head and a worker node (each its own raylet, one CPU each). The worker
    node is killed while both workers run a participant; its participant goes back to the queue
    without losing a try, the lost worker cannot be replaced (no CPU is left) and leaves, and the
    run finishes on the head. The actors keep their data on their nodes (``node_local``), so every
    trial file must come home into --out with its checksum."""
    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    from experiments.virtual_study import run_virtual_study

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        doomed = cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        result: dict[str, Any] = {}

        def study() -> None:
            try:
                result["json"] = run_virtual_study(
                    3,
                    7,
                    2,
                    trials=1,
                    max_attempts=1,
                    out=tmp_path / "vs",
                    ray=cluster.address,
                    node_local=True,
                    place_timeout_s=60.0,
                )
            except BaseException as exc:
                result["error"] = exc

        thread = threading.Thread(target=study)
        thread.start()
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not (tmp_path / "vs" / "participants").exists():
            time.sleep(0.5)  # the first participant done: both workers have had one
            if not thread.is_alive():
                break
        if thread.is_alive():
            cluster.remove_node(doomed)
        thread.join(timeout=900)
        assert not thread.is_alive()
        if "error" in result:
            raise result["error"]
        vs = result["json"]
        assert vs["workers_lost"], "the node was killed before the run ended: a worker must have been lost"
        records = sorted((tmp_path / "vs" / "participants").glob("*.json"))
        assert [p.name for p in records] == ["00000.json", "00001.json", "00002.json"]
        for path in records:
            record = json.loads(path.read_text())
            assert record["files"], "each participant recorded trials"
            for rel, checksum in record["files"].items():
                data = (tmp_path / "vs" / rel).read_bytes()
                assert hashlib.sha256(data).hexdigest() == checksum
            for row in record["rows"]:
                assert row["trial_file"] is None or Path(row["trial_file"]).is_relative_to(tmp_path / "vs")
    finally:
        if ray.is_initialized():
            ray.shutdown()
        cluster.shutdown()


def test_a_ray_client_address_without_grpc_says_what_to_install(
    fake_ray: FakeRay, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import importlib.util

    from control.errors import ComanipError
    from experiments.virtual_study import run_virtual_study

    real = importlib.util.find_spec
    monkeypatch.setattr(fake_ray, "is_initialized", lambda: False, raising=False)
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "grpc" else real(name, *a))
    with pytest.raises(ComanipError, match=r"Ray Client, which needs grpcio: pip install 'comanip\[ray\]'"):
        run_virtual_study(1, 1, 1, trials=1, max_attempts=1, out=tmp_path / "x", ray="ray://head:10001")


def test_node_local_is_refused_without_ray(tmp_path: Path) -> None:
    from control.errors import ComanipError
    from experiments.virtual_study import run_virtual_study

    with pytest.raises(ComanipError, match="--node-local is for --ray"):
        run_virtual_study(1, 1, 1, out=tmp_path / "x", node_local=True)


def test_a_quiet_progress_prints_nothing_and_keeps_the_lost_workers_messages() -> None:
    log = io.StringIO()
    quiet = Progress(2, stream=log, show=False)
    quiet.started(0, 0)
    quiet.lost(0, "worker 0: ActorDiedError: the node died", 0)
    quiet.finished(1, 1, 3.0)
    quiet.close()
    assert log.getvalue() == ""
    assert quiet.lost_messages == ["worker 0: ActorDiedError: the node died"]
