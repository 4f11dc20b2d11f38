"""The anchor of ``comanip bench server``: a bare FastAPI app with one route and one SELECT.

    python -m experiments.bench.anchor --port 8123 --database-url sqlite:///.../comanip.sqlite3

``GET /anchor/participants/{id}`` reads one participant row by its primary key through the same
engine the project uses (:func:`server.core.db.make_engine`: the same pool and SQLite pragmas)
and answers its three columns as JSON, served by uvicorn as ``comanip serve`` is (one process,
``proxy_headers`` off). No authentication, middleware, ORM, validation of a body or live
updates: what is left is the floor any route of the project pays on this machine and database,
so ``bench server`` can give each route's latency as a multiple of it.
"""

from __future__ import annotations

import argparse

from fastapi import FastAPI, HTTPException
from sqlalchemy import text

from server.core.db import make_engine

ROUTE = "GET /anchor/participants/{id}"


def create_anchor_app(database_url: str) -> FastAPI:
    engine = make_engine(database_url)
    app = FastAPI()
    query = text("SELECT id, code, enrolment_index FROM participants WHERE id = :id")

    @app.get("/anchor/participants/{pid}")
    def one(pid: int) -> dict[str, object]:
        with engine.connect() as conn:
            row = conn.execute(query, {"id": pid}).first()
        if row is None:
            raise HTTPException(404, "no such participant")
        return {"id": row[0], "code": row[1], "enrolment_index": row[2]}

    @app.get("/anchor/health")
    def health() -> dict[str, bool]:
        return {"ok": True}

    return app


def main(argv: list[str] | None = None) -> None:
    import uvicorn

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--database-url", required=True)
    args = parser.parse_args(argv)
    uvicorn.run(
        create_anchor_app(args.database_url), host="127.0.0.1", port=args.port, log_level="warning", proxy_headers=False
    )


if __name__ == "__main__":
    main()
