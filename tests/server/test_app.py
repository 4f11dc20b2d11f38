from fastapi.testclient import TestClient

from server.app import create_app


def test_health_and_landing_page_are_served():
    client = TestClient(create_app())
    assert client.get("/api/health").json()["status"] == "ok"
    page = client.get("/")
    assert page.status_code == 200
    assert "comanip" in page.text
