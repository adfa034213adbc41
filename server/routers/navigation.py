"""Closed-loop navigation from a workspace's start to its goal, and its results (server.navigation_host)."""
from fastapi import APIRouter, Path, Response

from server import responses as R
from server.deps import ExplorerDep, WorkspaceDep, job_response
from server.errors import ExplorerError
from server.schemas import NavigateRequest

router = APIRouter(prefix="/api/navigation", tags=["navigation"])
NAV_ID = Path(..., pattern=r"^n-[0-9a-f]{12}$")


def _host(ex):
    if ex.navigation is None:
        raise ExplorerError(503, "Navigation is not available in this build (nwm.planning is missing).")
    return ex.navigation


@router.post("/workspaces/{wid}", response_model=R.JobState, status_code=202,
             summary="Navigate closed loop from the workspace's start to its goal (202 + job; each plan step is a "
                     "navigate_step event of the workspace)")
def navigate(response: Response, ws: WorkspaceDep, body: NavigateRequest, ex: ExplorerDep):
    return job_response(ex, _host(ex).submit(ws, body), response)


@router.get("/results/{nav_id}", response_model=R.NavigationOut, summary="A navigation: route, plans, path, outcome")
def result(ex: ExplorerDep, nav_id: str = NAV_ID):
    return _host(ex).get(nav_id)
