"""Every endpoint answers malformed input with 4xx and a message, never 5xx: schemathesis
generates requests from the app's own OpenAPI spec (signed in, and anonymous). The suite tries
20 generated requests per operation on SQLite; the ``slow`` runs, 100, and on PostgreSQL too
(whose column limits SQLite does not enforce: test_trial_ends covers the one that bit)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings

from tests.server.conftest import Lab
from tests.server.test_api import enrolled_in_block_1


@pytest.fixture(scope="module", params=["sqlite", pytest.param("postgresql", marks=pytest.mark.slow)])
def fuzz_lab(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Lab]:
    tmp = tmp_path_factory.mktemp("fuzz")
    url = (
        f"sqlite:///{tmp / 'fuzz.sqlite3'}"
        if request.param == "sqlite"
        else request.getfixturevalue("postgres").new_database()
    )
    lab = Lab(tmp, url)
    # Something to find: participants in several states, a trial on record.
    p = enrolled_in_block_1(lab)
    lab.api.start_trial(p["session_id"])
    assert lab.control is not None
    lab.control.finish()
    lab.api.enrol("hri")
    lab.api.enrol("hhi")
    yield lab
    lab.close()


EXAMPLES = pytest.mark.parametrize("examples", [20, pytest.param(100, marks=pytest.mark.slow)])


def _fuzz(fuzz_lab: Lab, headers: dict[str, str], examples: int) -> list[str]:
    schema = schemathesis.openapi.from_asgi("/openapi.json", fuzz_lab.app)
    failures: list[str] = []
    for result in schema.get_all_operations():
        operation = result.ok()  # type: ignore[union-attr]
        if operation.path.endswith("/live"):
            continue  # event streams never end; their refusals are tested in test_console_api

        @given(case=operation.as_strategy())
        @settings(
            max_examples=examples,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            derandomize=True,
            database=None,
        )
        def run(case: schemathesis.Case) -> None:
            response = case.call(headers=headers)
            if response.status_code >= 500:
                failures.append(
                    f"{case.method} {case.formatted_path} body={case.body!r} -> {response.status_code} "
                    f"{response.text[:200]}"
                )
            elif response.status_code >= 400:
                assert "detail" in response.json(), f"{case.method} {case.formatted_path}: a 4xx without a message"

        run()
    return failures


@EXAMPLES
def test_no_request_makes_the_server_fail_signed_in(fuzz_lab: Lab, examples: int) -> None:
    failures = _fuzz(fuzz_lab, {"Authorization": f"Bearer {fuzz_lab.api.token}"}, examples)
    assert not failures, "\n".join(failures[:20])


@EXAMPLES
def test_no_request_makes_the_server_fail_anonymous(fuzz_lab: Lab, examples: int) -> None:
    failures = _fuzz(fuzz_lab, {}, examples)
    assert not failures, "\n".join(failures[:20])


def test_the_spec_covers_the_protocol(fuzz_lab: Lab, tmp_path: Path) -> None:
    paths = fuzz_lab.app.openapi()["paths"]
    for required in (
        "/api/studies/{key}/participants",
        "/api/sessions/{session_id}/transition",
        "/api/sessions/{session_id}/trials",
        "/api/trials/{attempt_id}/stop",
        "/api/participant/{token}/survey",
    ):
        assert required in paths


def test_every_route_declares_its_answer(fuzz_lab: Lab) -> None:
    """Each operation's success says what it answers: a JSON schema, or the media types of a file,
    an image or an event stream. (A script's typed client and the fuzzing above read them.)"""
    undeclared = []
    for path, operations in fuzz_lab.app.openapi()["paths"].items():
        for method, op in operations.items():
            if path in ("/", "/p/{token}", "/p/{token}/leader"):
                continue  # the pages
            success = {c: r for c, r in op["responses"].items() if c.startswith("2")}
            declared = any(
                media != "application/json" or bool(spec.get("schema"))
                for r in success.values()
                for media, spec in r.get("content", {}).items()
            )
            if not declared:
                undeclared.append(f"{method.upper()} {path}")
    assert not undeclared, undeclared
