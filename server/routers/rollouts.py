"""Rollouts: a path (waypoints or actions) from a start -> imagined frames, truth, the per-step error
(the hallucination meter). Also the one-image upload ("unknown environment")."""
import io

import numpy as np
from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import Response

from server import responses as R
from server.deps import ExplorerDep, IdPath, job_response, wait_job
from server.errors import ExplorerError
from server.explorer import PathSpec
from server.schemas import RolloutRequest
from server.sources import OOD_WARNING

router = APIRouter(prefix="/api", tags=["rollouts"])
KINDS = ("pred", "truth", "diff", "spread", "overlay", "context")


@router.post("/rollouts", response_model=R.JobState, summary="Queue a rollout (202 + job), or wait for it (`wait: true`, 200 + result)",
             responses={202: {"description": "queued: follow /api/jobs/{id}/events"},
                        503: {"description": "queue full (Retry-After)"}})
async def create_rollout(response: Response, body: RolloutRequest, ex: ExplorerDep, request: Request):
    path = PathSpec(source=body.source, start=body.start.as_list(), waypoints=body.waypoints, actions=body.actions,
                    speed=body.speed)
    spec = ex.spec_from(path, body.settings)
    job = ex.submit_rollout(spec, seeded=body.settings.seed is not None)
    if body.wait:
        await wait_job(job, body.wait_s, request, ex)
        ex.result_of(job) if job.status == "done" else None
    return job_response(ex, job, response)


@router.get("/rollouts/{rollout_id}", response_model=R.Rollout, response_model_exclude_unset=True,
            summary="A rollout's result (poses, actions, metrics, image URLs)")
def get_rollout(rollout_id: IdPath, ex: ExplorerDep, inline: bool = Query(
        False, description="the frames as PNG data URIs in this response instead of URLs (one request, not one a frame)")):
    result = ex.engine.results.get(rollout_id)
    if result is None:
        raise ExplorerError(404, f"No rollout {rollout_id!r} (the {ex.settings.result_cache} most recent are kept).")
    return result.to_response(inline=inline)


@router.get("/rollouts/{rollout_id}/images/{kind}/{index}.png", response_class=Response, responses={200: {"content": {"image/png": {}}}}, summary="One frame of a rollout as PNG")
def rollout_image(rollout_id: IdPath, kind: str, index: int, ex: ExplorerDep,
                  sample: int = Query(0, ge=0, le=255)):
    if kind not in KINDS:
        raise ExplorerError(404, f"image kind must be one of {KINDS}")
    result = ex.engine.results.get(rollout_id)
    if result is None:
        raise ExplorerError(404, f"No rollout {rollout_id!r}.")
    limit = len(result.context) if kind == "context" else result.n_pred
    if not 0 <= index < limit or sample >= result.pred.shape[0]:
        raise ExplorerError(404, f"no {kind} frame {index} (sample {sample}) in rollout {rollout_id}")
    try:
        data = result.image_png(kind, index, sample)
    except KeyError:
        raise ExplorerError(404, f"rollout {rollout_id} has no {kind} frames (truth and difference need a "
                                 "known world; the sample spread and its overlay need samples > 1)") from None
    return Response(data, media_type="image/png", headers={"cache-control": "max-age=3600"})


@router.post("/uploads", response_model=R.Upload, summary="Upload one image (PNG/JPEG/WebP body) as an unknown environment",
             openapi_extra={"requestBody": {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}},
                                                        "image/jpeg": {"schema": {"type": "string", "format": "binary"}}},
                                            "required": True}})
async def upload(request: Request, ex: ExplorerDep):
    from PIL import Image
    limit = ex.settings.max_upload_bytes
    raw = await request.body()
    if len(raw) == 0:
        raise ExplorerError(400, "The upload is empty: send the image file as the request body.")
    if len(raw) > limit:
        raise ExplorerError(413, f"The upload is {len(raw)} bytes; the limit is {limit}.")
    Image.MAX_IMAGE_PIXELS = ex.settings.max_upload_pixels
    try:
        img = Image.open(io.BytesIO(raw))
        if img.format not in ("PNG", "JPEG", "WEBP", "BMP", "GIF"):
            raise ExplorerError(415, f"Unsupported image type {img.format}; send PNG, JPEG or WebP.")
        w, h = img.size
        if w * h > ex.settings.max_upload_pixels or w < 8 or h < 8:
            raise ExplorerError(413, f"The image is {w}x{h}; it must have between 64 and "
                               f"{ex.settings.max_upload_pixels} pixels.")
        img.draft("RGB", (256, 256))
        arr = np.asarray(img.convert("RGB"), dtype=np.uint8)
    except ExplorerError:
        raise
    except Image.DecompressionBombError:
        raise ExplorerError(413, "The image decompresses to too many pixels; refusing it.") from None
    except Exception as e:  # noqa: BLE001 - not an image, truncated, ...
        raise ExplorerError(415, f"The upload is not a readable image ({type(e).__name__}).") from None
    uid = ex.engine.add_upload(arr)
    return {"upload_id": uid, "width": int(arr.shape[1]), "height": int(arr.shape[0]), "warning": OOD_WARNING}
