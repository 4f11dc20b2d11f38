"""Sign-in: no throttling (21.6 guesses/s; the right password accepted after 494
failures); usernames leaked by timing (an unknown one was not hashed); scrypt at N=2^14; the
cookie lacked ``Secure`` over TLS; a page on another port of the same host could write with the
operator's cookie."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.core import security
from server.core.config import Settings
from server.models import Operator

PASSWORD = "correct horse battery"


def app_with(tmp_path: Path, **settings: str) -> TestClient:
    cfg = Settings(data_dir=tmp_path / "data", admin_password=PASSWORD, secret_key="k", control="none", **settings)  # type: ignore[arg-type]
    return TestClient(create_app(cfg), client=("192.168.10.5", 40000))


def login(client: TestClient, username: str = "admin", password: str = PASSWORD) -> int:
    return client.post("/api/auth/login", json={"username": username, "password": password}).status_code


def test_passwords_are_argon2id_and_an_old_scrypt_hash_is_replaced_at_sign_in(tmp_path: Path) -> None:
    with app_with(tmp_path) as client:
        database = client.app.state.database  # type: ignore[attr-defined]
        with database.session() as db:
            admin = db.query(Operator).filter_by(username="admin").one()
            assert admin.password_hash.startswith("$argon2id$")
            salt = b"0123456789abcdef"
            digest = hashlib.scrypt(PASSWORD.encode(), salt=salt, dklen=32, n=2**14, r=8, p=1)
            admin.password_hash = f"scrypt$16384$8$1${salt.hex()}${digest.hex()}"
        assert login(client) == 200
        with database.session() as db:
            assert db.query(Operator).filter_by(username="admin").one().password_hash.startswith("$argon2id$")
        assert login(client) == 200


def test_an_unknown_username_costs_a_password_check_too(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []
    real = security._argon2_matches

    def counting(password: str, stored: str) -> bool:
        calls.append(stored)
        return real(password, stored)

    with app_with(tmp_path) as client:
        monkeypatch.setattr(security, "_argon2_matches", counting)
        assert login(client, "nobody", "whatever-password") == 401
        assert login(client, "admin", "wrong-password") == 401
    assert len(calls) == 2  # the same argon2 work for both
    assert calls[0].startswith("$argon2id$")


def test_failed_sign_ins_are_throttled_per_user_and_the_right_password_waits_too(tmp_path: Path) -> None:
    with app_with(tmp_path) as client:
        codes = [login(client, "admin", f"guess {i}") for i in range(5)]
        assert codes == [401] * 5
        refused = client.post("/api/auth/login", json={"username": "admin", "password": PASSWORD})
        assert refused.status_code == 429
        assert int(refused.headers["Retry-After"]) >= 1
        assert "too many failed sign-ins" in refused.json()["detail"]
        # Someone else's bad tries do not lock the operator out from their own console
        # (anyone could keep admin locked out with 5 bad tries a minute).
        other = TestClient(client.app, client=("192.168.10.6", 40000))
        assert login(other, "admin", PASSWORD) == 200


def test_guessing_from_many_addresses_meets_the_usernames_total_and_an_operator_unlocks_it(tmp_path: Path) -> None:
    with app_with(tmp_path, login_rate_per_user_total="8/hour") as client:
        codes = [
            login(TestClient(client.app, client=(f"192.168.20.{i}", 40000)), "admin", f"guess {i}") for i in range(10)
        ]
        assert codes == [401] * 8 + [429] * 2  # the backstop: 8 from all addresses together
        console = TestClient(client.app, client=("192.168.10.5", 40000))
        assert login(console, "admin", PASSWORD) == 429
        with client.app.state.database.session() as db:  # type: ignore[attr-defined]
            db.add(
                Operator(username="bob", password_hash=security.hash_password("bobs long password"), token_version=0)
            )
        token = (
            TestClient(client.app, client=("192.168.10.7", 40000))
            .post("/api/auth/login", json={"username": "bob", "password": "bobs long password"})
            .json()["token"]
        )
        unlocked = console.post("/api/auth/operators/admin/unlock", headers={"Authorization": f"Bearer {token}"})
        assert unlocked.status_code == 200
        assert login(console, "admin", PASSWORD) == 200


def test_parallel_sign_ins_are_counted_before_any_password_is_checked(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """40 parallel sign-ins checked 35 wrong passwords against a limit of 5 a minute."""
    from concurrent.futures import ThreadPoolExecutor

    from server.api.routes import auth

    checked: list[str] = []
    real = auth.check_password

    def counting(password: str, stored: str | None) -> tuple[bool, bool]:
        checked.append(password)
        return real(password, stored)

    with app_with(tmp_path) as client:
        monkeypatch.setattr(auth, "check_password", counting)
        with ThreadPoolExecutor(max_workers=40) as pool:
            codes = list(pool.map(lambda i: login(client, "admin", f"guess {i}"), range(40)))
    assert sorted(codes) == [401] * 5 + [429] * 35
    assert len(checked) == 5


def test_failed_sign_ins_are_throttled_per_address(tmp_path: Path) -> None:
    with app_with(tmp_path, login_rate_per_address="3/minute") as client:
        assert [login(client, f"user{i}", "x-password") for i in range(3)] == [401] * 3
        assert login(client, "admin", PASSWORD) == 429  # this address is over its limit
        elsewhere = TestClient(client.app, client=("192.168.10.9", 40000))
        assert login(elsewhere, "admin", PASSWORD) == 200


def test_the_cookie_is_secure_over_tls(tmp_path: Path) -> None:
    with app_with(tmp_path) as client:
        plain = client.post("/api/auth/login", json={"username": "admin", "password": PASSWORD})
        assert "secure" not in plain.headers["set-cookie"].lower()
        tls = TestClient(client.app, base_url="https://testserver", client=("192.168.10.5", 40000))
        secure = tls.post("/api/auth/login", json={"username": "admin", "password": PASSWORD})
        assert "secure" in secure.headers["set-cookie"].lower()


def test_a_cookie_signed_write_needs_this_servers_origin(tmp_path: Path) -> None:
    with app_with(tmp_path) as client:
        assert login(client) == 200  # the client now holds the cookie
        body = {"username": "dave", "password": "long enough password"}
        no_origin = client.post("/api/auth/operators", json=body)
        assert no_origin.status_code == 403
        assert "Origin" in no_origin.json()["detail"]
        other_port = client.post("/api/auth/operators", json=body, headers={"Origin": "http://testserver:8081"})
        assert other_port.status_code == 403
        own = client.post("/api/auth/operators", json=body, headers={"Origin": "http://testserver"})
        assert own.status_code in (200, 201), own.text
        assert client.get("/api/auth/me").status_code == 200  # reads need no Origin
        token = client.post("/api/auth/login", json={"username": "admin", "password": PASSWORD}).json()["token"]
        script = TestClient(client.app, client=("192.168.10.5", 40000))
        bearer = script.post(
            "/api/auth/operators",
            json={"username": "erin", "password": "long enough password"},
            headers={"Authorization": f"Bearer {token}"},
        )
        assert bearer.status_code in (200, 201)  # scripts with the token are not affected


def test_the_server_hashes_with_argon2id_at_its_full_cost() -> None:
    from argon2 import Type

    from tests.server.conftest import REAL_HASHER

    assert REAL_HASHER.type is Type.ID
    assert (REAL_HASHER.memory_cost, REAL_HASHER.time_cost) >= (65536, 3)  # 64 MiB, 3 passes (argon2-cffi's defaults)
    assert REAL_HASHER.hash("x").startswith("$argon2id$v=19$m=65536,t=3,")
