"""Fixtures of the server's tests: a database URL per backend (SQLite, and a real PostgreSQL
server started on loopback for the session), an app with a fake control process."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from argon2 import PasswordHasher
from fastapi.testclient import TestClient

from control.errors import ComanipError
from control.vocabulary import Outcome
from server.app import create_app
from server.client import ComanipClient
from server.core import security
from server.core.config import Settings
from server.core.pgtemp import PostgresServer
from server.runner import RunnerError, TrialOutcome, TrialRequest

ADMIN_PASSWORD = "test-admin-password"


# argon2id at the server's cost (64 MiB, 3 passes) is ~0.15 s a hash, and a test app creates its
# admin and signs in: ~0.4 s of every one of the hundreds of labs below. In this process the same
# algorithm runs at its smallest cost; the server's own parameters are asserted in test_sign_in
# (against REAL_HASHER), and the servers the tests start as processes hash as deployed.
REAL_HASHER = security.HASHER


@pytest.fixture(scope="session", autouse=True)
def _cheap_password_hashing() -> Iterator[None]:
    real, nobody = security.HASHER, security._NOBODY
    security.HASHER = PasswordHasher(time_cost=1, memory_cost=8, parallelism=1)
    security._NOBODY = security.HASHER.hash("nobody")
    yield
    security.HASHER, security._NOBODY = real, nobody


@pytest.fixture(scope="session")
def postgres() -> Iterator[PostgresServer]:
    try:
        server = PostgresServer()
    except ComanipError as exc:
        pytest.fail(str(exc))
    yield server
    server.stop()


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'comanip.sqlite3'}"
    server: PostgresServer = request.getfixturevalue("postgres")
    return server.new_database()


class FakeControl:
    """Stands in for the control process: accepts one trial at a time, ends it when told (as the
    worker's TrialEnded would), or refuses when ``refuse`` is set."""

    def __init__(self, on_ended: Callable[[TrialOutcome], None]) -> None:
        self.on_ended = on_ended
        self.requests: list[TrialRequest] = []
        self.running: str | None = None
        self.estops: list[str] = []
        self.released: list[list[str]] = []
        self.shown: list[tuple[str, float, list[float], list[float] | None]] = []
        self.refuse: str | RunnerError | None = None
        self.lock = threading.Lock()
        self.listeners: list[Callable[[Any], None]] = []

    def start(self) -> None:
        return None

    def run_trial(self, request: TrialRequest) -> str:
        with self.lock:
            if isinstance(self.refuse, RunnerError):
                raise self.refuse
            if self.refuse:
                raise RunnerError(self.refuse)
            if self.running is not None:
                raise RunnerError(f"already running {self.running}")
            self.requests.append(request)
            self.running = request.trial_key
            return f"/data/{request.trial_key}.arrow"

    def finish(
        self,
        outcome: Outcome = "completed",
        reason: str = "leader said done",
        result: dict[str, Any] | None = None,
        path: str | None = None,
    ) -> None:
        """End the running trial; ``path``: a real trial file (else a name that does not exist)."""
        key = self.running
        assert key is not None, "no trial is running"
        self.running = None
        self.on_ended(
            TrialOutcome(
                key,
                outcome,
                reason,
                path or f"/data/{key}.arrow",
                "ab" * 32,
                result or {"completion_time_s": 7.5},
                {"ft_left": 100},
            )
        )

    def stop_trial(self, trial_key: str, reason: str, *, completed: bool = False) -> bool:
        if self.running != trial_key:
            return False
        self.finish("completed" if completed else "stopped", reason)
        return True

    def on_stop_line(self, callback: Any) -> None:
        return None  # no worker: the E-STOP listener relays presses to the server (which calls estop)

    def estop(self, reason: str) -> None:
        self.estops.append(reason)

    def release_estop(self, press_ids: list[str]) -> None:
        self.released.append(list(press_ids))

    def show_pose(self, trial_key: str, t: float, board_pose: list[float], base_pose: list[float] | None) -> bool:
        if self.running is not None:
            return False
        self.shown.append((trial_key, t, board_pose, base_pose))
        return True

    def subscribe(self, listener: Callable[[Any], None]) -> None:
        self.listeners.append(listener)

    def status(self) -> dict[str, Any]:
        return {"running": True, "trial": self.running}

    def shutdown(self) -> None:
        return None


class Lab:
    """An app on a database, its fake control process and an operator client."""

    def __init__(
        self,
        tmp_path: Path,
        url: str,
        studies: dict[str, str] | None = None,
        *,
        site: str = "main",
        estop_listener: bool = False,
        **settings: Any,
    ) -> None:
        studies_dir = None
        if studies:
            studies_dir = tmp_path / "studies"
            studies_dir.mkdir(exist_ok=True)
            for key, text in studies.items():
                (studies_dir / f"{key}.toml").write_text(text)
        self.settings = Settings(
            data_dir=tmp_path / "data",
            database_url=url,
            admin_password=ADMIN_PASSWORD,
            secret_key="test-secret",
            control="none",
            studies_dir=studies_dir,
            site=site,
            # The E-STOP listener is a process of its own (server/estop_process.py, about half a
            # second to start): the tests that press it ask for it (the estop_lab fixture).
            estop_listener=estop_listener,
            **settings,
        )
        self.control: FakeControl | None = None

        def factory(settings: Settings, on_ended: Callable[[TrialOutcome], None]) -> FakeControl:
            self.control = FakeControl(on_ended)
            return self.control

        self.app = create_app(self.settings, runner_factory=factory)
        self.http = TestClient(self.app)
        self.http.__enter__()
        self.api = ComanipClient.for_app(self.http)
        self.api.login("admin", ADMIN_PASSWORD)

    def anonymous(self) -> TestClient:
        return self.http

    def close(self) -> None:
        self.http.__exit__(None, None, None)


@pytest.fixture
def lab(tmp_path: Path, db_url: str) -> Iterator[Lab]:
    the_lab = Lab(tmp_path, db_url)
    yield the_lab
    the_lab.close()


@pytest.fixture
def estop_lab(tmp_path: Path, db_url: str) -> Iterator[Lab]:
    """A Lab whose server runs its E-STOP listener process."""
    the_lab = Lab(tmp_path, db_url, estop_listener=True)
    yield the_lab
    the_lab.close()
