"""The browser pages: the operator's console, a participant's survey and the leader's
instruction view. Everything they load comes from this server (no CDN): they work offline."""

from __future__ import annotations

from importlib import resources
from typing import Annotated
from urllib.parse import urlsplit

from fastapi import APIRouter, Path, Request
from fastapi.responses import HTMLResponse

router = APIRouter(include_in_schema=False)
Token = Annotated[str, Path(max_length=400)]
# The pages load scripts and styles from this server only; the live 3D view is viser's own
# server on another port of the same host, embedded as a frame.
CSP = (
    "default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'; connect-src 'self'; frame-src "
    "http: https:; frame-ancestors 'self'"
)
HEADERS = {
    "Cache-Control": "no-store",
    "Content-Security-Policy": CSP,
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}


def page(name: str, headers: dict[str, str] = HEADERS) -> HTMLResponse:
    return HTMLResponse(resources.files("web").joinpath(f"static/{name}").read_text(), headers=headers)


def console_headers(estop_url: str | None) -> dict[str, str]:
    """The console may also reach the E-STOP's own listener (another port of this host)."""
    port = urlsplit(estop_url).port if estop_url else None
    if port is None:
        return HEADERS
    return {
        **HEADERS,
        "Content-Security-Policy": CSP.replace("connect-src 'self'", f"connect-src 'self' http://*:{port}"),
    }


@router.get("/")
def console(request: Request) -> HTMLResponse:
    return page("console.html", console_headers(request.app.state.estop_url))


@router.get("/p/{token}")
def survey(token: Token) -> HTMLResponse:
    return page("survey.html")


@router.get("/p/{token}/leader")
def leader(token: Token) -> HTMLResponse:
    return page("leader.html")
