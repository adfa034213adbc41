"""The app factory: ``create_app(settings)`` builds the FastAPI app with its routers, the model worker,
the viser scene behind the reverse proxy and the static page.

    uvicorn "server.app:create_app" --factory      # or: nwm serve
"""
from __future__ import annotations

import asyncio
import logging
import logging.handlers
import math
import secrets
from contextlib import asynccontextmanager
from pathlib import Path

import uvicorn
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from server.errors import ExplorerError
from server.explorer import Explorer
from server.middleware import AccessMiddleware
from server.settings import Settings

WEB = Path(__file__).resolve().parent.parent / "web"
log = logging.getLogger("nwm.server")

DESCRIPTION = """NWM Explorer: a CDiT world model (Navigation World Models, Bar et al. CVPR 2025) made
interactive. Draw a path on a map, roll the model out along it, compare the imagined frames with the
ground truth, drive live, rank policy samples and plan with CEM. Long work is a job: `POST` answers 202
with a job (queue position, ETA, an SSE stream of progress), or waits with `wait: true`. A full queue
answers 503 with Retry-After. Conventions: poses (x, y, yaw) in metres/radians, z up; per-step actions
are metric relative poses (dx forward, dy left, dyaw), converted to the official normalised action by
`nwm.data.actions`."""


def _setup_logging(settings: Settings) -> None:
    path = settings.log_path
    path.parent.mkdir(parents=True, exist_ok=True)
    root = logging.getLogger("nwm")
    if not any(getattr(h, "_nwm_log", None) == str(path) for h in root.handlers):
        handler = logging.handlers.RotatingFileHandler(path, maxBytes=5 << 20, backupCount=2)
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        handler._nwm_log = str(path)
        root.addHandler(handler)
    root.setLevel(logging.INFO)


def _clean(value):
    """JSON-safe copy of a validation error's context (no NaN/inf, no raw inputs)."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)[:200]


def _add_error_handlers(app: FastAPI, settings: Settings) -> None:
    """Clear 4xx answers; 503 + Retry-After when the model loads, the queue is full or storage fails; any
    other exception is the server's bug: 500 with an error id that the log names beside the traceback."""
    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        errors = [{"loc": [_clean(p) for p in e.get("loc", ())], "msg": _clean(e.get("msg")), "type": e.get("type")}
                  for e in exc.errors()[:20]]
        text = "; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in errors[:5])
        return JSONResponse({"detail": f"Invalid request: {text}", "errors": errors}, status_code=422)

    @app.exception_handler(ExplorerError)
    async def _explorer_error(request: Request, exc: ExplorerError):
        # 503 (the model loading, the queue full) says when to come back
        headers = {"Retry-After": str(settings.retry_after_s)} if exc.status == 503 else None
        return JSONResponse({"detail": str(exc)}, status_code=exc.status, headers=headers)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        status = exc.status_code if exc.status_code < 500 or exc.status_code == 503 else 422
        return JSONResponse({"detail": exc.detail}, status_code=status, headers=getattr(exc, "headers", None))

    @app.exception_handler(OSError)
    async def _storage(request: Request, exc: OSError):
        # A full disk (or any failed write of a session/export) is the server's trouble, not the request's:
        # 503 + Retry-After (the only 5xx sent on purpose); the atomic writer left the old file as it was.
        log.error("storage error on %s %s: %s", request.method, request.url.path, exc)
        reason = exc.strerror or type(exc).__name__
        return JSONResponse({"detail": f"The server could not read or write its files ({reason}); nothing was "
                                       "changed. Free space in its data folder and try again."},
                            status_code=503, headers={"Retry-After": str(settings.retry_after_s)})

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception):
        error_id = "e-" + secrets.token_hex(6)
        log.error("unexpected error %s on %s %s", error_id, request.method, request.url.path, exc_info=exc)
        return JSONResponse({"detail": f"The server failed on this request ({type(exc).__name__}); this is its bug, "
                                       f"not the request's. Report error id {error_id} (the server log has the "
                                       "traceback).", "error_id": error_id}, status_code=500)


def create_app(settings: Settings | None = None, *, start_worker: bool = True) -> FastAPI:
    settings = settings or Settings()
    settings.check_access()
    _setup_logging(settings)
    explorer = Explorer(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        import httpx
        # set when the server begins to stop (Server.shutdown); made here as an asyncio.Event binds to the loop
        # that first waits on it, and each TestClient runs the app on a loop of its own
        app.state.closing = asyncio.Event()
        app.state.http = httpx.AsyncClient(timeout=30.0)
        if start_worker:
            explorer.start()
        if settings.viser:
            from server.scene import ExplorerScene
            app.state.scene = explorer.scene = ExplorerScene(explorer)
        try:
            from server.navigation_host import NavigationHost
            from server.planning_host import PlanningHost
            explorer.planner = PlanningHost(explorer)
            explorer.navigation = NavigationHost(explorer)
        except ImportError as e:
            log.info("planning unavailable: %s", e)
        log.info("explorer started (model loading in the worker; viser %s)",
                 explorer.scene.port if explorer.scene else "off")
        try:
            yield
        finally:
            explorer.stop()
            if explorer.scene is not None:
                explorer.scene.stop()
            await app.state.http.aclose()

    app = FastAPI(title="NWM Explorer", version="0.1.0", description=DESCRIPTION, lifespan=lifespan,
                  openapi_tags=[{"name": t} for t in ("health", "options", "models", "worlds", "datasets", "rollouts",
                                                       "ab", "jobs", "drive", "workspaces", "planning", "sessions",
                                                       "export", "auth")])
    app.state.settings = settings
    app.state.explorer = explorer
    app.state.scene = None

    _add_error_handlers(app, settings)

    # ------------------------------------------------------------------ routers
    from server import proxy
    from server.routers import (ab, auth, datasets, drive, export, health, jobs, models, navigation, options,
                                planning, rollouts, sessions, workspaces, worlds)
    for r in (health, auth, options, models, worlds, datasets, rollouts, ab, jobs, drive, workspaces, planning,
              navigation, sessions, export):
        app.include_router(r.router)
    app.include_router(proxy.router)

    @app.get("/", include_in_schema=False)
    async def index():
        return FileResponse(WEB / "index.html", headers={"cache-control": "no-store"})

    if WEB.is_dir():
        app.mount("/static", StaticFiles(directory=WEB), name="static")

    if settings.cors_origins:
        from fastapi.middleware.cors import CORSMiddleware
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_credentials=True,
                           allow_methods=["GET", "POST", "PUT", "PATCH", "DELETE"], allow_headers=["*"])
    app.add_middleware(AccessMiddleware, token=settings.token,
                       max_body=max(settings.max_upload_bytes, 1 << 20))
    return app


class Server(uvicorn.Server):
    """uvicorn's server for the explorer app. On SIGTERM or Ctrl-C uvicorn waits for every open connection to
    close before it runs the app's shutdown, and an event stream (a page left open) never closes by itself, so
    the process would never exit: this sets ``app.state.closing`` as stopping begins, and the streams end."""

    def __init__(self, app: FastAPI, **config):
        super().__init__(uvicorn.Config(app, **config))
        self.app = app

    async def shutdown(self, sockets=None) -> None:
        self.app.state.closing.set()
        await super().shutdown(sockets)
