"""A/B: two checkpoints or two sampler settings on one trajectory (side-by-side strips, error curves).
Both sides share the start, the path and (unless given) one seed; a model other than the hosted one is
loaded in the worker and kept (the two most recent)."""
import asyncio

from fastapi import APIRouter, Query, Response

from server import responses as R
from server.deps import ExplorerDep, IdPath, WorkspaceDep, job_response
from server.errors import ExplorerError
from server.explorer import PathSpec
from server.schemas import ABRequest, WorkspaceAB

router = APIRouter(prefix="/api", tags=["ab"])


@router.post("/ab", response_model=R.JobState, summary="Compare two models or sampler settings on one path (202 + job, or wait)")
async def ab(response: Response, body: ABRequest, ex: ExplorerDep):
    path = PathSpec(source=body.source, start=body.start.as_list(), waypoints=body.waypoints, actions=body.actions,
                    replay_steps=body.replay_steps, speed=body.speed)
    job = ex.submit_ab(path, body.a, body.b)
    if body.wait:
        await asyncio.to_thread(job.wait, body.wait_s)
    return job_response(ex, job, response)


@router.get("/ab/{ab_id}", response_model=R.ABOut, response_model_exclude_unset=True, summary="An A/B result")
def ab_result(ab_id: IdPath, ex: ExplorerDep):
    out = ex.ab_results.get(ab_id)
    if out is None:
        raise ExplorerError(404, f"No A/B result {ab_id!r} (the 32 most recent are kept).")
    return out


@router.post("/workspaces/{wid}/ab", response_model=R.JobState, summary="A/B on the workspace's drawn path and start")
async def ws_ab(response: Response, ws: WorkspaceDep, body: WorkspaceAB, ex: ExplorerDep, wait: bool = Query(False),
                wait_s: float = Query(120, ge=0, le=600)):
    job = await asyncio.to_thread(ex.workspace_ab, ws, body.a, body.b)
    if wait:
        await asyncio.to_thread(job.wait, wait_s)
    return job_response(ex, job, response)
