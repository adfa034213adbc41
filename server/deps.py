"""Shared state for the routers (FastAPI dependencies) and small helpers."""
from __future__ import annotations

import asyncio
import json
from typing import Annotated

from fastapi import Depends, Path, Request, Response

from server import responses as R
from server.engine import RolloutResult
from server.explorer import Explorer
from server.jobs import Job
from server.schemas import ID_PATTERN
from server.workspace import Workspace

IdPath = Annotated[str, Path(pattern=ID_PATTERN, max_length=64)]


def get_explorer(request: Request) -> Explorer:
    return request.app.state.explorer


ExplorerDep = Annotated[Explorer, Depends(get_explorer)]


def get_workspace(wid: IdPath, ex: ExplorerDep) -> Workspace:
    """The workspace named by the route's ``{wid}`` (made on first use)."""
    return ex.workspaces.get(wid)


WorkspaceDep = Annotated[Workspace, Depends(get_workspace)]


def get_closing(request: Request) -> asyncio.Event:
    """Set once the server begins to stop: an event stream ends then (server.app.Server)."""
    return request.app.state.closing


ClosingDep = Annotated[asyncio.Event, Depends(get_closing)]


async def wait_any(*events: asyncio.Event, timeout: float) -> bool:
    """Wait until one of ``events`` is set, for at most ``timeout`` seconds; whether one was."""
    waits = [asyncio.ensure_future(e.wait()) for e in events]
    try:
        done, _ = await asyncio.wait(waits, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for w in waits:
            w.cancel()
    return bool(done)


def job_json(ex: Explorer, job: Job) -> dict:
    out = job.summary()
    out["position"] = ex.queue.position(job)
    out["eta_s"] = ex.queue.eta_s(job)
    out["events"] = f"/api/jobs/{job.id}/events"
    result = job.result
    if job.status == "done" and isinstance(result, (RolloutResult, dict)):   # a rollout, a plan, an A/B
        out["result"] = result.to_json() if isinstance(result, RolloutResult) else result
    return out


async def wait_job(job: Job, timeout: float, request: Request | None = None, ex: Explorer | None = None) -> bool:
    """Wait for a job (``wait: true``). Given the request, a client that disconnects while waiting cancels
    the job, unless another request shares it or it has callbacks (a workspace follows it)."""
    if request is None:
        return await asyncio.to_thread(job.wait, timeout)
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while True:
        left = end - loop.time()
        if await asyncio.to_thread(job.wait, max(0.0, min(0.25, left))):
            return True
        if left <= 0:
            return False
        if await request.is_disconnected():
            if ex is not None and job.requesters <= 1 and not job.on_done:
                ex.queue.cancel(job.id)
            return False


def job_response(ex: Explorer, job: Job, response: Response) -> R.JobState:
    """A job as its typed state, its status code set on the route's ``response``: 200 with the result once done,
    the error's status (4xx) when it failed, timed out (408) or was cancelled (409), else 202 with its Location."""
    state = R.JobState(**job_json(ex, job))
    if job.status == "done":
        if isinstance(state.result, dict):
            state.result["cached"] = job.cached
        response.status_code = 200
    elif job.done:   # error, cancelled, timeout: the request's fault or the client's choice
        response.status_code = job.error_status if job.status == "error" else (408 if job.status == "timeout" else 409)
        state.detail = f"job {job.status}: {job.error}"
    else:
        response.status_code = 202
        response.headers["location"] = f"/api/jobs/{job.id}"
    return state


def sse(data: dict, event: str | None = None) -> str:
    head = f"event: {event}\n" if event else ""
    return f"{head}data: {json.dumps(data, allow_nan=False, default=str)}\n\n"
