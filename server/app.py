"""The FastAPI application. At this stage it serves the console's landing page and health."""

from __future__ import annotations

from importlib import resources
from typing import Any

from fastapi import FastAPI
from fastapi.responses import HTMLResponse

from server import __version__


def create_app() -> FastAPI:
    app = FastAPI(title="comanip", version=__version__)

    @app.get("/api/health")
    def health() -> dict[str, Any]:
        return {"status": "ok", "version": __version__}

    @app.get("/", response_class=HTMLResponse)
    def index() -> str:
        return resources.files("web").joinpath("static/index.html").read_text()

    return app
