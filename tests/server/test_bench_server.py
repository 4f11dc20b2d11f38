"""``comanip bench server`` (issue 15): many clients against two sites on one database. The suite
runs a short one on SQLite; the PostgreSQL run is the slow twin (the full 50 clients x 60 s is a
measurement, reported in the notes, not a test)."""

from __future__ import annotations

import pytest

from server.bench_server import bench_server
from server.core.pgtemp import PostgresServer


def _check(result: dict, database: str) -> None:
    run = result["databases"][database]
    assert result["ok"] is True, run["errors"]
    assert run["server_errors_5xx"] == 0
    assert run["no_answer"] == 0
    assert run["lost_writes"] == {"participants": 0, "notes": 0, "trials": 0}
    assert run["acknowledged"]["participants"] > 0
    assert run["acknowledged"]["notes"] > 0
    assert run["trials_left_running"] == 0
    assert run["most_running_trials_per_site"]["site-a"] <= 1
    assert run["most_running_trials_per_site"]["site-b"] <= 1
    assert "POST /api/sessions/{id}/trials" in run["routes"]
    route = run["routes"]["GET /api/participant/{token}"]
    assert route["requests"] > 0
    assert route["p50_ms"] <= route["p99_ms"]


def test_bench_server_on_sqlite_answers_every_route_and_loses_nothing() -> None:
    _check(bench_server(clients=5, seconds=3.0, databases=("sqlite",)), "sqlite")


@pytest.mark.slow
def test_bench_server_on_postgresql(postgres: PostgresServer) -> None:
    _check(bench_server(clients=10, seconds=10.0, databases=("postgresql",), database_url=postgres.new_database()), "postgresql")
