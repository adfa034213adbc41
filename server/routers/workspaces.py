"""Per-client state (one workspace per tab): the map, start, waypoints, knobs, the last rollout, and an
event stream the page follows; the viser client in the tab's iframe draws the same workspace."""
import asyncio

import numpy as np
from fastapi import APIRouter, Path, Query
from fastapi.responses import StreamingResponse

from server.errors import ExplorerError
from server.deps import ExplorerDep, IdPath, job_response, sse
from server.schemas import PointBody, SelectFrame, WaypointsBody, WorkspaceUpdate

router = APIRouter(prefix="/api/workspaces", tags=["workspaces"])


@router.post("", summary="A new workspace id (one per tab)")
def new_workspace(ex: ExplorerDep):
    ws = ex.ws(ex.workspaces.new_id())
    return ws.to_json()


@router.get("/{wid}", summary="A workspace's state (created on first use)")
def get_workspace(wid: IdPath, ex: ExplorerDep):
    return ex.ws(wid).to_json()


@router.patch("/{wid}", summary="Change the map, start, waypoints, knobs, goal or frame")
def update_workspace(wid: IdPath, body: WorkspaceUpdate, ex: ExplorerDep):
    ws = ex.ws(wid)
    if body.world is not None and (body.world.family != ws.family or body.world.seed != ws.seed):
        ex.set_world(ws, body.world.family, body.world.seed)
    if body.start is not None:
        ex.set_start(ws, body.start.as_list())
    if body.waypoints is not None:
        ex.set_waypoints(ws, body.waypoints)
    if body.speed is not None:
        ws.speed = body.speed
        ws.emit("waypoints", reason="speed", count=len(ws.waypoints))
    if body.settings is not None:
        ex.update_settings(ws, **body.settings.model_dump())
    if body.upload_id is not None:
        if ex.engine.uploads.get(body.upload_id) is None:
            raise ExplorerError(404, f"No uploaded image {body.upload_id!r}.")
        ws.upload_id = body.upload_id
    if body.use_upload is not None:
        ws.use_upload = bool(body.use_upload and ws.upload_id)
        ws.emit("source", use_upload=ws.use_upload)
    if body.goal is not None:
        ws.goal = np.array(body.goal.as_list())
        ws.emit("goal", goal=ws.goal.tolist())
    if body.frame is not None:
        ex.set_frame(ws, body.frame)
    return ws.to_json()


@router.post("/{wid}/random-start", summary="Move the start to a random free pose")
def random_start(wid: IdPath, ex: ExplorerDep):
    ws = ex.ws(wid)
    ex.random_start(ws)
    return ws.to_json()


@router.post("/{wid}/waypoints", summary="Add a waypoint (as a click on the ground does)")
def add_waypoint(wid: IdPath, body: PointBody, ex: ExplorerDep):
    ws = ex.ws(wid)
    ex.add_waypoint(ws, (body.x, body.y))
    return ws.to_json()


@router.put("/{wid}/waypoints", summary="Replace all waypoints")
def set_waypoints(wid: IdPath, body: WaypointsBody, ex: ExplorerDep):
    ws = ex.ws(wid)
    ex.set_waypoints(ws, body.waypoints)
    return ws.to_json()


@router.put("/{wid}/waypoints/{index}", summary="Move one waypoint (drag)")
def move_waypoint(wid: IdPath, body: PointBody, ex: ExplorerDep, index: int = Path(..., ge=0, le=255)):
    ws = ex.ws(wid)
    ex.move_waypoint(ws, index, (body.x, body.y))
    return ws.to_json()


@router.delete("/{wid}/waypoints/last", summary="Undo the last waypoint")
def undo_waypoint(wid: IdPath, ex: ExplorerDep):
    ws = ex.ws(wid)
    ex.delete_waypoint(ws)
    return ws.to_json()


@router.delete("/{wid}/waypoints/{index}", summary="Delete one waypoint")
def delete_waypoint(wid: IdPath, ex: ExplorerDep, index: int = Path(..., ge=0, le=255)):
    ws = ex.ws(wid)
    ex.delete_waypoint(ws, index)
    return ws.to_json()


@router.delete("/{wid}/waypoints", summary="Clear the path")
def clear_waypoints(wid: IdPath, ex: ExplorerDep):
    ws = ex.ws(wid)
    ex.set_waypoints(ws, [])
    return ws.to_json()


@router.get("/{wid}/path", summary="The drawn path resampled into per-step actions (what a rollout will use)")
def path_preview(wid: IdPath, ex: ExplorerDep):
    ws = ex.ws(wid)
    out = ex.path_preview(ws)
    n, out["cost_s"] = ex.path_cost(ws, out)
    out["predictions"] = n if out["steps"] else 0
    return out


@router.post("/{wid}/rollout", summary="Roll the drawn path out (202 + job; the scene and page update)")
async def rollout(wid: IdPath, ex: ExplorerDep, wait: bool = Query(False), wait_s: float = Query(60, ge=0, le=600)):
    ws = ex.ws(wid)
    job = await asyncio.to_thread(ex.workspace_rollout, ws)
    if wait:
        await asyncio.to_thread(job.wait, wait_s)
    return job_response(ex, job, waited=wait)


@router.post("/{wid}/frame", summary="Scrub the timeline to a frame")
def select_frame(wid: IdPath, body: SelectFrame, ex: ExplorerDep):
    ws = ex.ws(wid)
    ex.set_frame(ws, body.frame)
    return {"frame": ws.frame}


@router.get("/{wid}/events", summary="Server-sent events of a workspace (waypoints, rollouts, frames, drive, plans)")
async def events(wid: IdPath, ex: ExplorerDep, since: int = Query(-1, ge=-1)):
    ws = ex.ws(wid)

    async def stream():
        yield sse(ws.to_json(), "state")
        last = since
        idle = 0.0
        while True:
            fresh = [e for e in list(ws.events) if e["seq"] > last]
            for ev in fresh:
                last = ev["seq"]
                yield sse(ev, ev["type"])
            if not fresh:
                await asyncio.sleep(0.1)
                idle += 0.1
                if idle >= 15:
                    idle = 0.0
                    yield ": ping\n\n"
            else:
                idle = 0.0
    return StreamingResponse(stream(), media_type="text/event-stream", headers={"cache-control": "no-store"})
