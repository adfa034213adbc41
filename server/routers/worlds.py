"""The embedded world: families, maps (for drawing), minimaps, truth views, free start poses, and the
path resampler (a drawn polyline -> per-step actions)."""
import base64

import numpy as np
from fastapi import APIRouter, Path, Query
from fastapi.responses import Response

from server import paths, responses as R
from server.deps import ExplorerDep
from server.engine import png_bytes
from server.sources import get_map, render_truth
from server.errors import ExplorerError
from server.schemas import Family, PathRequest, TruthRequest
from server.schemas import Pose

router = APIRouter(prefix="/api", tags=["worlds"])
SeedPath = Path(..., ge=0, lt=2_000_000)


@router.get("/worlds", response_model=R.Worlds, summary="Map families, seed ranges and the camera")
def worlds():
    from nwm.worlds import CAMERA, FAMILIES, FPS, HELDOUT_SEEDS, METRIC_WAYPOINT_SPACING, TRAIN_SEEDS
    return {"families": list(FAMILIES), "train_seeds": [TRAIN_SEEDS.start, TRAIN_SEEDS.stop],
            "heldout_seeds": [HELDOUT_SEEDS.start, HELDOUT_SEEDS.stop], "camera": CAMERA.to_dict(),
            "fps": FPS, "metric_waypoint_spacing": METRIC_WAYPOINT_SPACING}


@router.get("/worlds/{family}/{seed}", response_model=R.WorldMapOut, summary="A map: wall faces, solids, pillars, bounds (for drawing)")
def world(family: Family, seed: int = SeedPath):
    from nwm.worlds import split_of
    m = get_map(family, seed)
    return {**m.to_dict(), "split": split_of(seed)}


@router.get("/worlds/{family}/{seed}/minimap.png", response_class=Response, responses={200: {"content": {"image/png": {}}}}, summary="A top-down minimap")
def minimap(family: Family, seed: int = SeedPath, size: int = Query(256, ge=64, le=1024)):
    from nwm.worlds.preview import draw_map
    return Response(png_bytes(draw_map(get_map(family, seed), size)), media_type="image/png")


@router.get("/worlds/{family}/{seed}/start", response_model=Pose, summary="A free start pose (deterministic per draw)")
def start_pose(family: Family, seed: int = SeedPath, draw: int = Query(0, ge=0, le=2**31 - 1)):
    m = get_map(family, seed)
    pose = m.sample_free_poses(1, np.random.default_rng([seed, draw]), clearance=0.6)[0]
    return {"x": float(pose[0]), "y": float(pose[1]), "yaw": float(pose[2])}


@router.get("/worlds/{family}/{seed}/view.png", response_class=Response, responses={200: {"content": {"image/png": {}}}}, summary="The ground-truth view at one pose")
def view(family: Family, seed: int = SeedPath, x: float = Query(..., ge=-1000, le=1000, allow_inf_nan=False),
         y: float = Query(..., ge=-1000, le=1000, allow_inf_nan=False),
         yaw: float = Query(0.0, ge=-20, le=20, allow_inf_nan=False), size: int = Query(64, ge=16, le=256)):
    get_map(family, seed)
    return Response(png_bytes(render_truth(family, seed, [[x, y, yaw]], size)[0]), media_type="image/png")


@router.post("/worlds/truth", response_model=R.Frames, summary="Ground-truth views at many poses (base64 PNGs)")
def truth(body: TruthRequest):
    get_map(body.world.family, body.world.seed)
    frames = render_truth(body.world.family, body.world.seed, body.poses, body.size)
    return {"frames": [base64.b64encode(png_bytes(f)).decode() for f in frames], "size": body.size}


@router.post("/paths/resample", response_model=R.Resampled, summary="A drawn polyline -> per-step metric actions and model actions")
def resample(body: PathRequest, ex: ExplorerDep):
    spacing = ex.engine.spacing
    steps, poses = ex.path_steps(body.start.as_list(), body.waypoints, body.speed, body.time_skip, body.block)
    return {"spacing": spacing, "step_length": spacing * body.speed, "steps": steps.tolist(), "poses": poses.tolist(),
            "actions": paths.model_actions(steps, spacing).tolist() if len(steps) else []}
