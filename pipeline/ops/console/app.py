"""The console's FastAPI app: pages (Jinja2), a JSON API, sign-in, sessions, CSRF.

Pages: ``/pending`` (recommendations awaiting an operator: approve or reject), ``/actions``
(per action: phase, criteria against the ledger, promote / demote), ``/bundle`` (the bundle in
flight: manifest, gate and plots, recent downlink). The JSON API under ``/api`` serves the same
views and operations to scripts (the phase-5 emulation's scripted operator): sign in with
``POST /api/session``, then send the returned token as ``X-CSRF-Token``.

Every POST carries the session's CSRF token; every operation is recorded with the signed-in
operator's name. What an operation did (or why it stopped) is shown on the next page.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates
from starlette.middleware.sessions import SessionMiddleware

from pipeline.ops.console import auth, csrf, operations, views
from pipeline.ops.console.settings import ConsoleSettings
from schemas.errors import PipelineError

HERE = Path(__file__).parent
log = logging.getLogger("pipeline.ops.console")
#: A session lasts a shift.
SESSION_MAX_AGE_S = 12 * 3600


class _RefusedError(Exception):
    """A request refused before anything was done (status, message)."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


def _fmt_s(seconds: float | None) -> str:
    """A mission-time duration for people: ``2 h 05 min``, ``45 s``."""
    if seconds is None:
        return "-"
    s = int(round(seconds))
    sign, s = ("-" if s < 0 else ""), abs(s)
    if s >= 86400:
        return f"{sign}{s // 86400} d {s % 86400 // 3600:02d} h"
    if s >= 3600:
        return f"{sign}{s // 3600} h {s % 3600 // 60:02d} min"
    if s >= 60:
        return f"{sign}{s // 60} min {s % 60:02d} s"
    return f"{sign}{s} s"


def _fmt_t(seconds: float | None) -> str:
    """A mission time (seconds since the mission epoch) as ``day 12 03:04:05``."""
    if seconds is None:
        return "-"
    s = int(seconds)
    return f"day {s // 86400} {s % 86400 // 3600:02d}:{s % 3600 // 60:02d}:{s % 60:02d}"


def create_app(settings: ConsoleSettings, ledger: Any = None,
               sources: views.Sources | None = None) -> FastAPI:
    """The console app for one mission.

    Args:
        settings: What to serve (:class:`ConsoleSettings`).
        ledger: An open :class:`pipeline.ops.ledger.Ledger` (default: opened from
            ``settings.ledger_url``).
        sources: The bundle and report (default: loaded from ``settings``).
    """
    if ledger is None:
        from pipeline.ops.ledger import Ledger

        ledger = Ledger(settings.ledger_url)
    src = sources or views.Sources.load(settings.bundle, settings.mission, settings.validate_dir,
                                        settings.approval_expiry_s)
    app = FastAPI(title=f"{settings.mission.name} operator console", docs_url=None,
                  redoc_url=None, openapi_url=None)
    app.add_middleware(SessionMiddleware, secret_key=settings.session_secret,
                       session_cookie="cubesat_console", max_age=SESSION_MAX_AGE_S,
                       same_site="strict", https_only=False)
    app.mount("/static", StaticFiles(directory=HERE / "static"), name="static")
    templates = Jinja2Templates(directory=HERE / "templates")
    templates.env.filters["dur"] = _fmt_s
    templates.env.filters["mtime"] = _fmt_t
    app.state.settings, app.state.ledger, app.state.sources = settings, ledger, src
    throttle = auth.SignInThrottle()

    def check_password(name: str, password: str) -> str | None:
        """None when the operator may sign in, else what the page says."""
        wait = throttle.wait_s(name)
        if wait > 0:
            log.warning("sign-in of %r refused: too many wrong passwords", name)
            return f"too many wrong passwords for {name!r}; try again in {wait / 60:.0f} min"
        if not auth.verify_password(ledger.operator_hash(name), password):
            throttle.failed(name)
            log.warning("sign-in refused for %r", name)
            return "wrong operator name or password"
        throttle.succeeded(name)
        return None
    if src.trust is not None:  # weigh the criteria once before the first page asks
        threading.Thread(target=views.actions, args=(src, ledger), daemon=True).start()

    def page(request: Request, name: str, **context: Any) -> HTMLResponse:
        flash = request.session.pop("flash", None)
        return templates.TemplateResponse(request, name, {
            "mission": settings.mission.name, "operator": request.session.get("operator"),
            "csrf": csrf.token(request.session), "flash": flash, **context})

    def signed_in(request: Request) -> str | None:
        return request.session.get("operator")

    async def form_checked(request: Request) -> Any:
        form = await request.form()
        if not csrf.valid(request.session, form.get(csrf.FIELD)):
            raise _RefusedError(403, "refused: the form's CSRF token is missing or not this "
                                "session's; reload the page and try again")
        return form

    def api_checked(request: Request) -> str:
        operator = signed_in(request)
        if operator is None:
            raise _RefusedError(401, "sign in first: POST /api/session")
        if not csrf.valid(request.session, request.headers.get(csrf.HEADER)):
            raise _RefusedError(403, "refused: missing or wrong X-CSRF-Token header")
        return operator

    def done(request: Request, outcome: operations.Outcome, to: str) -> RedirectResponse:
        request.session["flash"] = outcome.as_dict()
        (log.info if outcome.ok else log.warning)("%s: %s %s", request.session.get("operator"),
                                                  outcome.title, outcome.error)
        return RedirectResponse(to, status_code=303)

    @app.exception_handler(_RefusedError)
    async def _refused(request: Request, exc: _RefusedError):
        if request.url.path.startswith("/api/"):
            return JSONResponse({"error": str(exc)}, status_code=exc.status)
        return templates.TemplateResponse(
            request, "error.html", {"mission": settings.mission.name, "message": str(exc),
                                    "operator": request.session.get("operator"),
                                    "csrf": csrf.token(request.session), "flash": None},
            status_code=exc.status)

    @app.exception_handler(PipelineError)
    async def _failed(request: Request, exc: PipelineError):
        if request.url.path.startswith("/api/"):
            return JSONResponse({"error": str(exc)}, status_code=400)
        return templates.TemplateResponse(
            request, "error.html", {"mission": settings.mission.name, "message": str(exc),
                                    "operator": request.session.get("operator"),
                                    "csrf": csrf.token(request.session), "flash": None},
            status_code=400)

    # -- sign-in ---------------------------------------------------------------------------

    @app.get("/login", response_class=HTMLResponse)
    def login_page(request: Request):
        return page(request, "login.html", error=None)

    @app.post("/login")
    async def login(request: Request):
        form = await form_checked(request)
        name, password = str(form.get("operator", "")), str(form.get("password", ""))
        refused = check_password(name, password)
        if refused is not None:
            return page(request, "login.html", error=refused)
        request.session.clear()  # a fresh session (and CSRF token) per sign-in
        request.session["operator"] = name
        return RedirectResponse("/pending", status_code=303)

    @app.post("/logout")
    async def logout(request: Request):
        await form_checked(request)
        request.session.clear()
        return RedirectResponse("/login", status_code=303)

    # -- pages -----------------------------------------------------------------------------

    @app.get("/")
    def root():
        return RedirectResponse("/pending", status_code=303)

    @app.get("/pending", response_class=HTMLResponse)
    def pending_page(request: Request):
        if signed_in(request) is None:
            return RedirectResponse("/login", status_code=303)
        action = request.query_params.get("action")
        if action is not None and action not in src.bundle.action_spec.names:
            raise _RefusedError(404, f"no action {action!r}; the bundle has "
                                     f"{list(src.bundle.action_spec.names)}")
        return page(request, "pending.html", view=views.pending(src, ledger, action=action),
                    tab="pending")

    @app.post("/pending/approve")
    async def approve_form(request: Request):
        form = await form_checked(request)
        operator = signed_in(request)
        if operator is None:
            return RedirectResponse("/login", status_code=303)
        ids = [int(v) for v in form.getlist("id") if str(v).isdigit()]
        return done(request, operations.approve(settings, ledger, ids, operator), "/pending")

    @app.post("/pending/{decision_id}/reject")
    async def reject_form(request: Request, decision_id: int):
        form = await form_checked(request)
        operator = signed_in(request)
        if operator is None:
            return RedirectResponse("/login", status_code=303)
        outcome = operations.reject(ledger, decision_id, operator, str(form.get("reason", "")))
        return done(request, outcome, "/pending")

    @app.get("/actions", response_class=HTMLResponse)
    def actions_page(request: Request):
        if signed_in(request) is None:
            return RedirectResponse("/login", status_code=303)
        return page(request, "actions.html", view=views.actions(src, ledger), tab="actions",
                    has_key=settings.update_key is not None)

    @app.post("/actions/{action}/{verb}")
    async def phase_form(request: Request, action: str, verb: str):
        form = await form_checked(request)
        operator = signed_in(request)
        if operator is None:
            return RedirectResponse("/login", status_code=303)
        if verb not in ("promote", "demote"):
            raise _RefusedError(404, f"no operation {verb!r}; known: promote, demote")
        fn = operations.promote if verb == "promote" else operations.demote
        outcome = fn(settings, ledger, src, action, operator, str(form.get("reason", "")))
        return done(request, outcome, "/actions")

    @app.get("/bundle", response_class=HTMLResponse)
    def bundle_page(request: Request):
        if signed_in(request) is None:
            return RedirectResponse("/login", status_code=303)
        return page(request, "bundle.html", view=views.bundle(src, ledger), tab="bundle")

    @app.get("/plots/{name}")
    def plot(request: Request, name: str):
        if signed_in(request) is None:
            raise _RefusedError(401, "sign in first")
        if name not in src.plots():
            raise _RefusedError(404, f"no plot {name!r}")
        return FileResponse(Path(src.validate_dir) / name, media_type="image/png")

    # -- JSON API --------------------------------------------------------------------------

    @app.post("/api/session")
    async def api_session(request: Request):
        if request.headers.get("content-type", "").split(";")[0] != "application/json":
            raise _RefusedError(415, "send JSON: {\"operator\": ..., \"password\": ...}")
        body = await request.json()
        name, password = str(body.get("operator", "")), str(body.get("password", ""))
        refused = check_password(name, password)
        if refused is not None:
            raise _RefusedError(401, refused)
        request.session.clear()
        request.session["operator"] = name
        return {"operator": name, "csrf": csrf.token(request.session)}

    def _json_view(request: Request, build):
        if signed_in(request) is None:
            raise _RefusedError(401, "sign in first: POST /api/session")
        return JSONResponse(_plain(build()))

    @app.get("/api/pending")
    def api_pending(request: Request):
        return _json_view(request, lambda: views.pending(src, ledger))

    @app.get("/api/actions")
    def api_actions(request: Request):
        return _json_view(request, lambda: views.actions(src, ledger))

    @app.post("/api/approve")
    async def api_approve(request: Request):
        operator = api_checked(request)
        body = await request.json()
        outcome = operations.approve(settings, ledger, list(body.get("ids", [])), operator)
        return JSONResponse(outcome.as_dict(), status_code=200 if outcome.ok else 409)

    @app.post("/api/decisions/{decision_id}/reject")
    async def api_reject(request: Request, decision_id: int):
        operator = api_checked(request)
        body = await request.json()
        outcome = operations.reject(ledger, decision_id, operator, str(body.get("reason", "")))
        return JSONResponse(outcome.as_dict(), status_code=200 if outcome.ok else 409)

    return app


def _plain(value: Any) -> Any:
    """JSON-able: numpy scalars and tuples become Python floats and lists."""
    import numpy as np

    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def serve(settings: ConsoleSettings) -> None:
    """Run the console with uvicorn on ``settings.host:settings.port`` (blocks)."""
    import uvicorn

    uvicorn.run(create_app(settings), host=settings.host, port=settings.port,
                log_level="info", access_log=False)
