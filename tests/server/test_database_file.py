"""A SQLite file deleted or replaced under the running server: writes went on
answering 201 into the unlinked file, and the next start found the database empty (9
participants, then 0). Now every request after the change is refused 503, saying why."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from server.client import ApiError
from tests.server.conftest import ADMIN_PASSWORD, Lab


@pytest.mark.parametrize("how", ["deleted", "replaced"])
def test_a_deleted_or_replaced_database_file_stops_the_server_taking_requests(tmp_path: Path, how: str) -> None:
    lab = Lab(tmp_path, f"sqlite:///{tmp_path / 'comanip.sqlite3'}")
    try:
        lab.api.enrol("hri")
        db = tmp_path / "comanip.sqlite3"
        if how == "deleted":
            db.unlink()
        else:
            shutil.copy(db, tmp_path / "copy.sqlite3")
            (tmp_path / "copy.sqlite3").replace(db)  # the same bytes, another file
        with pytest.raises(ApiError) as refused:
            lab.api.enrol("hri")
        assert refused.value.status == 503
        assert f"was {'deleted' if how == 'deleted' else 'replaced by another file'} while the server ran" in str(
            refused.value
        )
        with pytest.raises(ApiError) as again:
            lab.api.login("admin", ADMIN_PASSWORD)
        assert again.value.status == 503
    finally:
        lab.close()
