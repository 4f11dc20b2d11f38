"""``comanip bench server``: many clients against two sites on one database. The suite
runs a short one on SQLite; the PostgreSQL run is the slow twin (the full 50 clients x 60 s is a
measurement, reported in the notes, not a test)."""

from __future__ import annotations

import pytest

from control.errors import ComanipError
from experiments.bench.server import bench_server
from server.core.pgtemp import PostgresServer


def _check(result: dict, database: str, clients: int) -> None:
    run = result["databases"][database][str(clients)]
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
    if run["participants"]:
        assert run["routes"]["GET /api/participant/{token}"]["requests"] > 0
    route = run["routes"]["GET /api/sessions/{id}"]
    assert route["requests"] > 0
    assert route["p50_ms"] <= route["p99_ms"]
    # The anchor ran on the same database with the same clients: every route is a multiple of it.
    anchor = run["anchor"]
    assert anchor["route"] == "GET /anchor/participants/{id}"
    assert anchor["requests"] > 0
    assert anchor["statuses"] == {"200": anchor["requests"]}
    assert route["p50_x_anchor"] == pytest.approx(route["p50_ms"] / anchor["p50_ms"])
    assert route["p99_x_anchor"] == pytest.approx(route["p99_ms"] / anchor["p99_ms"])
    # The E-STOP probe: presses at the site's own listener and at its route, none lost.
    probe = run["estop_probe"]
    assert probe["lost"] == 0
    assert probe["listener"]["presses"] >= 1
    assert probe["route"]["presses"] >= 1
    assert (
        probe["stop_sent"]["listener"]["presses"] == probe["listener"]["presses"]
    )  # each answer said when the stop went out


def test_bench_server_on_sqlite_answers_every_route_and_loses_nothing_at_each_client_count() -> None:
    result = bench_server(clients=(1, 5), seconds=3.0, databases=("sqlite",), streams=40)
    assert result["clients"] == [1, 5]
    for n in (1, 5):
        _check(result, "sqlite", n)
    streams = result["databases"]["sqlite"]["5"]["estop_probe"]["streams"]
    assert streams["open"] + streams.get("refused_429", 0) == 40  # past the caps: refused, counted
    assert streams.get("refused_429", 0) > 0
    one = result["databases"]["sqlite"]["1"]
    assert (one["operators"], one["participants"]) == (1, 0)


def test_bench_server_refuses_bad_client_counts() -> None:
    with pytest.raises(ComanipError, match="positive"):
        bench_server(clients=(0,), seconds=1.0, databases=("sqlite",))
    with pytest.raises(ComanipError, match="one --clients"):
        bench_server(clients=(1, 10), seconds=1.0, databases=("postgresql",), database_url="postgresql://x/y")


@pytest.mark.slow
def test_bench_server_on_postgresql(postgres: PostgresServer) -> None:
    _check(
        bench_server(clients=10, seconds=10.0, databases=("postgresql",), database_url=postgres.new_database()),
        "postgresql",
        10,
    )
