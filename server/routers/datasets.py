"""Datasets (docs/explorer.md, What a person can do, item 1): trajectory-folder datasets configured by name in the server settings.
Pick a start frame (its recorded frames are the context), roll a drawn path out from it, or replay the
recorded trajectory through the model next to its real frames. The truth of a dataset path is the
oracle's render when the dataset carries its map, else the nearest recorded frame (by pose)."""
import asyncio

from fastapi import APIRouter, Path, Query, Response
from fastapi.responses import Response

from nwm.checkpoints import NAME_PATTERN
from server import responses as R
from server.deps import ExplorerDep, WorkspaceDep, job_response, wait_job
from server.engine import png_bytes
from server.errors import ExplorerError
from server.schemas import TRAJ_PATTERN, DatasetRef, DatasetReplay, DatasetSource, WorkspaceReplay

router = APIRouter(prefix="/api", tags=["datasets"])
NamePath = Path(..., pattern=NAME_PATTERN, max_length=64)
TrajPath = Path(..., pattern=TRAJ_PATTERN, max_length=128)


def _traj(traj: str) -> str:
    if ".." in traj:
        raise ExplorerError(404, "a trajectory name is an id, not a path")
    return traj


@router.get("/datasets", response_model=R.DatasetList, summary="The configured datasets (names, splits, spacing, what the truth is)")
def list_datasets(ex: ExplorerDep):
    return R.DatasetList(datasets=ex.engine.datasets.listing())


@router.get("/datasets/{name}", response_model=R.DatasetInfo, summary="One dataset")
def dataset_info(ex: ExplorerDep, name: str = NamePath):
    return ex.engine.datasets.info(name)


@router.get("/datasets/{name}/trajectories", response_model=R.TrajectoryPage, summary="A page of a dataset's trajectories (optionally one split)")
def trajectories(ex: ExplorerDep, name: str = NamePath,
                 split: str | None = Query(None, pattern=r"^[A-Za-z0-9_.-]{1,64}$"),
                 offset: int = Query(0, ge=0, le=1_000_000), limit: int = Query(50, ge=1, le=500)):
    return ex.engine.datasets.trajectories(name, split, offset, limit, ex.engine.image_size)


@router.get("/datasets/{name}/trajectories/{traj}", response_model=R.TrajectoryDetail, summary="A trajectory: its recorded poses and frame URLs")
def trajectory(ex: ExplorerDep, name: str = NamePath, traj: str = TrajPath):
    return ex.engine.datasets.trajectory(name, _traj(traj), ex.engine.image_size)


@router.get("/datasets/{name}/trajectories/{traj}/frames/{t}.png", response_class=Response, responses={200: {"content": {"image/png": {}}}}, summary="One recorded frame (model size)")
def frame(ex: ExplorerDep, name: str = NamePath, traj: str = TrajPath, t: int = Path(..., ge=0, le=1_000_000)):
    dh = ex.engine.datasets
    ref = DatasetRef(name=name, traj=_traj(traj), t=t)
    dh.resolve(ref, ex.engine.image_size)
    img = dh.frames(ref, [t], ex.engine.image_size)[0]
    return Response(png_bytes(img), media_type="image/png", headers={"cache-control": "max-age=3600"})


@router.post("/datasets/{name}/trajectories/{traj}/replay", response_model=R.JobState, summary="Replay the recorded motion from frame t through the model, beside the real frames")
async def replay(response: Response, body: DatasetReplay, ex: ExplorerDep, name: str = NamePath, traj: str = TrajPath):
    ex.check_model(body.model)
    ref = DatasetSource(name=name, traj=_traj(traj), t=body.t)
    spec = ex.dataset_replay_spec(ref, body.steps, body.settings, model=body.model)
    job = ex.submit_rollout(spec, seeded=body.settings.seed is not None)
    if body.wait:
        await wait_job(job, body.wait_s)
        ex.result_of(job) if job.status == "done" else None
    return job_response(ex, job, response)


# --- on a workspace (what the page and the scene use) ------------------------------------------------
@router.put("/workspaces/{wid}/dataset-start", response_model=R.WorkspaceState, summary="Start from a dataset frame (its map when it has one)")
def ws_dataset_start(ws: WorkspaceDep, body: DatasetRef, ex: ExplorerDep):
    ex.set_dataset_start(ws, body)
    return ws.to_json()


@router.delete("/workspaces/{wid}/dataset-start", response_model=R.WorkspaceState, summary="Back to a map start pose")
def ws_dataset_clear(ws: WorkspaceDep, ex: ExplorerDep):
    ex.clear_dataset(ws)
    return ws.to_json()


@router.post("/workspaces/{wid}/replay", response_model=R.JobState, summary="Replay the workspace's dataset trajectory from its start frame")
async def ws_replay(response: Response,
                    ws: WorkspaceDep, body: WorkspaceReplay, ex: ExplorerDep, wait: bool = Query(False),
                    wait_s: float = Query(60, ge=0, le=600)):
    job = await asyncio.to_thread(ex.workspace_replay, ws, body.steps)
    if wait:
        await asyncio.to_thread(job.wait, wait_s)
    return job_response(ex, job, response)
