"""Planning (items 5-7): policy samples ranked by energy, CEM, constraints. Served by
``server.planning_host`` when ``nwm.planning`` is present; otherwise these answer 409 with the reason."""
from typing import Optional

from fastapi import APIRouter, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field

from server import responses as R
from server.deps import ExplorerDep, IdPath, WorkspaceDep, job_response, wait_job
from server.errors import ExplorerError
from server.schemas import (MAX_ZONES, PLAN_ID_PATTERN, PLANNING_WORLD_MODEL_HELP, CandidateRef, Circle,
                            PlanningWorldModel, PlanRequest, RankRequest, Rect, WorkspacePlan)

router = APIRouter(prefix="/api/planning", tags=["planning"])


def _planner(ex):
    if ex.planner is None:
        raise ExplorerError(409, "Planning is not available in this build (nwm.planning is not installed yet).")
    return ex.planner


@router.get("/presets", response_model=R.Presets, summary="Constraint presets (action rules) and their descriptions")
def presets(ex: ExplorerDep):
    return {"presets": _planner(ex).presets()}


@router.post("/rank", response_model=R.JobState, summary="Sample N policy trajectories toward a goal and rank them by energy")
async def rank(response: Response, body: RankRequest, ex: ExplorerDep, request: Request):
    job = _planner(ex).submit("rank", body)
    if body.wait:
        await wait_job(job, body.wait_s, request, ex)
    return job_response(ex, job, response)


@router.post("/cem", response_model=R.JobState, summary="Plan with CEM (populations and elites per iteration)")
async def cem(response: Response, body: PlanRequest, ex: ExplorerDep, request: Request):
    job = _planner(ex).submit("plan", body)
    if body.wait:
        await wait_job(job, body.wait_s, request, ex)
    return job_response(ex, job, response)


@router.get("/results/{plan_id}", response_model=R.PlanningOut, response_model_exclude_unset=True,
            summary="A ranking or plan result")
def result(plan_id: IdPath, ex: ExplorerDep):
    record = _planner(ex).get(plan_id)
    if record is None:
        raise ExplorerError(404, f"No planning result {plan_id!r}.")
    return record.out


# --- the same, on a workspace (what the page and the scene use) --------------------------------------------

class ZonesBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    zones: list[Rect] = Field(..., max_length=MAX_ZONES)
    circles: list[Circle] = Field(default_factory=list, max_length=MAX_ZONES)


@router.post("/workspaces/{wid}/rank", response_model=R.JobState, summary="Rank policy samples toward the workspace's goal")
def ws_rank(response: Response, ws: WorkspaceDep, body: WorkspacePlan, ex: ExplorerDep):
    job = _planner(ex).workspace_run(ws, "rank", body.n, body.preset, body.horizon, body.world_model, body.time_skip)
    return job_response(ex, job, response)


@router.post("/workspaces/{wid}/plan", response_model=R.JobState, summary="Plan with CEM toward the workspace's goal")
def ws_plan(response: Response, ws: WorkspaceDep, body: WorkspacePlan, ex: ExplorerDep):
    job = _planner(ex).workspace_run(ws, "plan", body.n, body.preset, body.horizon, body.world_model, body.time_skip)
    return job_response(ex, job, response)


@router.post("/workspaces/{wid}/candidates/{index}/rollout", response_model=R.JobState, summary="Roll out one candidate (-1: the CEM plan)")
def ws_candidate(response: Response, ws: WorkspaceDep, index: int, ex: ExplorerDep,
                 plan_id: Optional[str] = Query(None, pattern=PLAN_ID_PATTERN,
                                                description="whose candidate (default: the ranking, else the plan)")):
    if not -1 <= index <= 255:
        raise ExplorerError(422, "candidate index out of range")
    job = _planner(ex).rollout_candidate(ws, index, plan_id)
    return job_response(ex, job, response)


@router.post("/workspaces/{wid}/candidate-path", response_model=R.WorkspaceState,
             summary="Make a candidate the drawn path (its poses become the waypoints)")
def ws_candidate_path(ws: WorkspaceDep, body: CandidateRef, ex: ExplorerDep):
    _planner(ex).candidate_as_path(ws, body.index, body.plan_id)
    return ws.to_json()


@router.put("/workspaces/{wid}/selected", response_model=CandidateRef,
            summary="Select a candidate: the scene highlights it as the page's ranking table does")
def ws_select(ws: WorkspaceDep, body: CandidateRef, ex: ExplorerDep):
    _planner(ex).select_candidate(ws, body.index, body.plan_id)
    return body


@router.put("/workspaces/{wid}/forbidden", response_model=R.WorkspaceState, summary="Set the forbidden zones (S_safe) of a workspace")
def ws_zones(ws: WorkspaceDep, body: ZonesBody, ex: ExplorerDep):
    ex.set_forbidden(ws, [[z.xmin, z.ymin, z.xmax, z.ymax] for z in body.zones],
                     [[c.x, c.y, c.radius] for c in body.circles])
    return ws.to_json()
