"""Per-client state (one workspace per tab): the map, start, waypoints, knobs, the last rollout, and an
event stream the page follows; the viser client in the tab's iframe draws the same workspace."""
import asyncio

from fastapi import APIRouter, Path, Query, Response
from fastapi.responses import StreamingResponse

from server import responses as R
from server.deps import ClosingDep, ExplorerDep, WorkspaceDep, job_response, sse, wait_any
from server.schemas import PointBody, RolloutShown, SelectFrame, WaypointsBody, WorkspaceUpdate
from server.schemas import PathPreview

SSE_PING_S = 15.0   # a comment line on an idle event stream, so that proxies keep it open
router = APIRouter(prefix="/api/workspaces", tags=["workspaces"])


@router.post("", response_model=R.WorkspaceState, summary="A new workspace id (one per tab)")
def new_workspace(ex: ExplorerDep):
    return ex.workspaces.get(ex.workspaces.new_id()).to_json()


@router.get("/{wid}", response_model=R.WorkspaceState, summary="A workspace's state (created on first use)")
def get_workspace(ws: WorkspaceDep):
    return ws.to_json()


@router.patch("/{wid}", response_model=R.WorkspaceState, summary="Change the map, start, waypoints, knobs, goal, frame or constraint preset")
def update_workspace(ws: WorkspaceDep, body: WorkspaceUpdate, ex: ExplorerDep):
    if body.world is not None and (body.world.family != ws.family or body.world.seed != ws.seed):
        ex.set_world(ws, body.world.family, body.world.seed)
    if body.start is not None:
        ex.set_start(ws, body.start.as_list())
    if body.waypoints is not None:
        ex.set_waypoints(ws, body.waypoints)
    if body.speed is not None:
        ex.set_speed(ws, body.speed)
    if body.settings is not None:
        ex.update_settings(ws, **body.settings.model_dump())
    if body.upload_id is not None:
        ex.set_upload(ws, body.upload_id)
    if body.use_upload is not None:
        ex.use_upload(ws, body.use_upload)
    if body.goal is not None:
        ex.set_goal(ws, body.goal.as_list())
    if body.frame is not None:
        ex.set_frame(ws, body.frame)
    if "preset" in body.model_fields_set:
        ex.set_preset(ws, body.preset)
    return ws.to_json()


@router.post("/{wid}/random-start", response_model=R.WorkspaceState, summary="Move the start to a random free pose")
def random_start(ws: WorkspaceDep, ex: ExplorerDep):
    ex.random_start(ws)
    return ws.to_json()


@router.post("/{wid}/waypoints", response_model=R.WorkspaceState, summary="Add a waypoint (as a click on the ground does)")
def add_waypoint(ws: WorkspaceDep, body: PointBody, ex: ExplorerDep):
    ex.add_waypoint(ws, (body.x, body.y))
    return ws.to_json()


@router.put("/{wid}/waypoints", response_model=R.WorkspaceState, summary="Replace all waypoints")
def set_waypoints(ws: WorkspaceDep, body: WaypointsBody, ex: ExplorerDep):
    ex.set_waypoints(ws, body.waypoints)
    return ws.to_json()


@router.put("/{wid}/waypoints/{index}", response_model=R.WorkspaceState, summary="Move one waypoint (drag)")
def move_waypoint(ws: WorkspaceDep, body: PointBody, ex: ExplorerDep, index: int = Path(..., ge=0, le=255)):
    ex.move_waypoint(ws, index, (body.x, body.y))
    return ws.to_json()


@router.delete("/{wid}/waypoints/last", response_model=R.WorkspaceState, summary="Undo the last waypoint")
def undo_waypoint(ws: WorkspaceDep, ex: ExplorerDep):
    ex.delete_waypoint(ws)
    return ws.to_json()


@router.delete("/{wid}/waypoints/{index}", response_model=R.WorkspaceState, summary="Delete one waypoint")
def delete_waypoint(ws: WorkspaceDep, ex: ExplorerDep, index: int = Path(..., ge=0, le=255)):
    ex.delete_waypoint(ws, index)
    return ws.to_json()


@router.delete("/{wid}/waypoints", response_model=R.WorkspaceState, summary="Clear the path")
def clear_waypoints(ws: WorkspaceDep, ex: ExplorerDep):
    ex.set_waypoints(ws, [])
    return ws.to_json()


@router.get("/{wid}/path", response_model=PathPreview, summary="The drawn path resampled into per-step actions (what a rollout will use)")
def path_preview(ws: WorkspaceDep, ex: ExplorerDep):
    out = ex.path_preview(ws)
    n, out.cost_s = ex.path_cost(ws, out)
    out.predictions = n if out.steps else 0
    return out


@router.post("/{wid}/rollout", response_model=R.JobState, summary="Roll the drawn path out (202 + job; the scene and page update)")
async def rollout(response: Response, ws: WorkspaceDep, ex: ExplorerDep, wait: bool = Query(False),
                  wait_s: float = Query(60, ge=0, le=600)):
    job = await asyncio.to_thread(ex.workspace_rollout, ws)
    if wait:
        await asyncio.to_thread(job.wait, wait_s)
    return job_response(ex, job, response)


@router.post("/{wid}/frame", response_model=R.FrameAt, summary="Scrub the timeline to a frame")
def select_frame(ws: WorkspaceDep, body: SelectFrame, ex: ExplorerDep):
    ex.set_frame(ws, body.frame)
    return {"frame": ws.frame}


@router.post("/{wid}/shown", response_model=R.Shown, summary="The page has shown a rollout's frames (the scene draws it now)")
def rollout_shown(ws: WorkspaceDep, body: RolloutShown):
    ws.emit("rollout_shown", rollout_id=body.rollout_id)
    return {"rollout_id": body.rollout_id}


@router.get("/{wid}/events", response_class=StreamingResponse, responses={200: {"content": {"text/event-stream": {}}}}, summary="Server-sent events of a workspace (waypoints, rollouts, frames, drive, plans)")
async def events(ws: WorkspaceDep, closing: ClosingDep, since: int = Query(-1, ge=-1)):

    async def stream():
        loop, woken = asyncio.get_running_loop(), asyncio.Event()

        def wake():   # called from the emitting thread
            try:
                loop.call_soon_threadsafe(woken.set)
            except RuntimeError:   # the loop has closed: the page has gone
                pass
        with ws.followed(wake):   # while it runs, the scene lets the page show a rollout's frames first
            yield sse(ws.to_json(), "state")
            last = since
            while not closing.is_set():
                woken.clear()     # before reading: an event emitted from here on wakes the wait below
                fresh = [e for e in list(ws.events) if e["seq"] > last]
                for ev in fresh:
                    last = ev["seq"]
                    yield sse(ev, ev["type"])
                if not fresh and not await wait_any(woken, closing, timeout=SSE_PING_S):
                    yield ": ping\n\n"
    return StreamingResponse(stream(), media_type="text/event-stream", headers={"cache-control": "no-store"})
