from fastapi.testclient import TestClient

from server.app import create_app
from tests.server.conftest import Lab


def test_health_and_landing_page_are_served():
    client = TestClient(create_app())
    assert client.get("/api/health").json()["status"] == "ok"
    page = client.get("/")
    assert page.status_code == 200
    assert "comanip" in page.text


def test_the_openapi_says_how_to_sign_in_and_what_each_error_means(lab: Lab) -> None:
    spec = lab.http.get("/openapi.json").json()
    schemes = spec["components"]["securitySchemes"]
    assert schemes["bearer"] == {"type": "http", "scheme": "bearer", "description": schemes["bearer"]["description"]}
    assert schemes["console-cookie"]["in"] == "cookie"
    operator_operations = 0
    for path, operations in spec["paths"].items():
        for method, op in operations.items():
            if path.startswith(("/api/participant/{token}", "/api/health", "/api/auth/login", "/api/control/estop")):
                continue
            operator_operations += 1
            assert {"bearer": []} in op.get("security", []), (method, path)
            assert "401" in op["responses"], (method, path)
            if set(op["tags"]) & {"protocol", "studies"}:
                assert {"403", "404", "409"} <= set(op["responses"]), (method, path)
                assert op["responses"]["409"]["content"]["application/json"]["schema"] == {
                    "$ref": "#/components/schemas/Problem"
                }
    assert operator_operations >= 30
    # The main answers are documented: an attempt, a session, an enrolment, a sign-in.
    answers = {
        ("/api/trials/{attempt_id}", "get", "200"): "Attempt",
        ("/api/sessions/{session_id}/trials", "post", "201"): "Attempt",
        ("/api/sessions/{session_id}", "get", "200"): "SessionView",
        ("/api/sessions/{session_id}/trials/{schedule_index}/exclude", "post", "200"): "SessionView",
        ("/api/studies/{key}/participants", "post", "201"): "Enrolment",
        ("/api/auth/login", "post", "200"): "SignIn",
    }
    for (path, method, code), model in answers.items():
        assert (
            spec["paths"][path][method]["responses"][code]["content"]["application/json"]["schema"]["$ref"]
            == f"#/components/schemas/{model}"
        ), path
    assert {"id", "state", "outcome", "reason", "metrics", "trial_file"} <= set(
        spec["components"]["schemas"]["Attempt"]["properties"]
    )
    participant = spec["paths"]["/api/participant/{token}/survey"]["get"]
    assert "403" in participant["responses"]
    assert "security" not in participant


def test_the_api_docs_load_nothing_from_outside_this_machine(lab: Lab) -> None:
    assert "cdn.redoc.ly" not in lab.http.get("/api-docs/redoc.js").text  # its logo, drawn from here
    for page, asset in (("/docs", "/static/api-docs/swagger-ui-bundle.js"), ("/redoc", "/api-docs/redoc.js")):
        html = lab.http.get(page).text
        assert asset in html
        assert "http://" not in html, page
        assert "https://" not in html, page
        assert lab.http.get(asset).status_code == 200
    assert lab.http.get("/static/api-docs/swagger-ui.css").status_code == 200
