"""Export a rollout as GIF or H.264 mp4 with its action overlay; files are ids in the exports folder."""
import re

from fastapi import APIRouter, Path
from fastapi.responses import FileResponse

from server import responses as R
from server.deps import ExplorerDep, IdPath
from server.errors import ExplorerError
from server.schemas import ExportRequest

router = APIRouter(prefix="/api", tags=["export"])
EXPORT_NAME = re.compile(r"^r-[0-9a-f]{12}-[1-8]x-[tp]-[0-9.]{1,5}fps\.(gif|mp4)$")
MEDIA = {"gif": "image/gif", "mp4": "video/mp4"}


def _export(ex, rollout_id, fmt, fps=4.0, scale=4, truth=True):
    from server.export import export_rollout
    result = ex.engine.results.get(rollout_id)
    if result is None:
        raise ExplorerError(404, f"No rollout {rollout_id!r} to export (the {ex.settings.result_cache} most recent "
                           "are kept); run it again.")
    return export_rollout(result, fmt, ex.exports_dir, fps, scale, truth)


@router.post("/export", response_model=R.Exported, summary="Write a GIF/mp4 of a rollout; returns its URL")
def export(body: ExportRequest, ex: ExplorerDep):
    path = _export(ex, body.rollout_id, body.format, body.fps, body.scale, body.truth)
    return {"name": path.name, "url": f"/api/exports/{path.name}", "bytes": path.stat().st_size,
            "media_type": MEDIA[body.format]}


@router.get("/rollouts/{rollout_id}/export.{fmt}", response_class=FileResponse, responses={200: {"content": {"image/gif": {}, "video/mp4": {}}}}, summary="Download a rollout as GIF or mp4 directly")
def export_direct(rollout_id: IdPath, fmt: str, ex: ExplorerDep):
    if fmt not in MEDIA:
        raise ExplorerError(404, "format must be gif or mp4")
    path = _export(ex, rollout_id, fmt)
    return FileResponse(path, media_type=MEDIA[fmt], filename=path.name)


@router.get("/exports/{name}", response_class=FileResponse, responses={200: {"content": {"image/gif": {}, "video/mp4": {}}}}, summary="A written export file (by its name, never a path)")
def get_export(ex: ExplorerDep, name: str = Path(..., max_length=80)):
    if not EXPORT_NAME.match(name):
        raise ExplorerError(404, f"{name!r} is not an export name.")
    path = ex.exports_dir / name
    if not path.is_file():
        raise ExplorerError(404, f"No export {name!r}.")
    return FileResponse(path, media_type=MEDIA[name.rsplit(".", 1)[1]], filename=name)
