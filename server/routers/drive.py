"""Live drive: one prediction per step from the workspace's current pose (keys I/J/K/L on the page)."""
import base64

from fastapi import APIRouter

from server import responses as R
from server.deps import ExplorerDep
from server.schemas import DriveStart, DriveStep

router = APIRouter(prefix="/api/drive", tags=["drive"])


@router.post("/start", response_model=R.DriveStarted, summary="Start (or restart) driving in a workspace from its start pose")
def start(body: DriveStart, ex: ExplorerDep):
    ws = ex.workspaces.get(body.workspace or ex.workspaces.new_id())
    if body.world is not None:
        ex.set_world(ws, body.world.family, body.world.seed)
    if body.upload_id is not None:
        ex.set_upload(ws, body.upload_id)
        ex.use_upload(ws, True)
    if body.start is not None:
        ex.set_start(ws, body.start.as_list())
    ex.update_settings(ws, **body.settings.model_dump(include={"sampler", "steps", "timestep_spacing", "seed"}))
    estimate = ex.engine.drive_estimate(ws.settings.sampler, ws.settings.steps)
    return R.DriveStarted(workspace=ws.id, pose=ex.drive_reset(ws), t=0, step_estimate_s=estimate.step_estimate_s,
                          live=estimate.live, note=estimate.note)


@router.post("/step", response_model=R.DriveStepped, summary="One step: (dx, dy [m], dyaw [deg], time shift k) -> the imagined frame")
def step(body: DriveStep, ex: ExplorerDep):
    ws = ex.workspaces.get(body.workspace)
    out = ex.drive_step(ws, body.dx, body.dy, body.dyaw_deg, body.time_shift)
    return {"workspace": ws.id, "t": out.t, "pose": out.pose, "action": out.action, "metric": out.metric,
            "metrics": out.metrics, "latency_ms": out.latency_ms, "compute_ms": out.compute_ms,
            "collided": out.collided, "collisions": out.collisions, "seconds": out.seconds,
            "max_move_m": out.max_move_m, "capped": out.capped, "off_support": out.off_support,
            "seed": out.seed, "frame_png": base64.b64encode(out.frame_png).decode(),
            "truth_png": base64.b64encode(out.truth_png).decode() if out.truth_png else None}
