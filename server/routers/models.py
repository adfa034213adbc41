"""Which model is hosted, its card, and the checkpoint switcher (names are ids, never paths)."""
from fastapi import APIRouter

from server.deps import ExplorerDep
from server.explorer import RequestError
from server.schemas import SelectModel

router = APIRouter(prefix="/api/models", tags=["models"])


@router.get("", summary="Models this server can host, and the current one")
def list_models(ex: ExplorerDep):
    from server.model_host import available_models
    return {"current": ex.engine.card.get("name"), "models": available_models()}


@router.get("/current", summary="The model card of the hosted model (config, metrics, warnings)")
def current(ex: ExplorerDep):
    if not ex.engine.card:
        raise RequestError("The model is still loading; try again in a few seconds.", 503)
    return ex.engine.card


@router.post("/select", summary="Switch the hosted model (runs in the worker; queued like any job)")
def select(body: SelectModel, ex: ExplorerDep):
    from server.model_host import available_models
    names = {m["name"] for m in available_models()}
    if body.name not in names:
        raise RequestError(f"No model named {body.name!r}; available: {sorted(names)}.", 404)
    job = ex.queue.submit("load_model", lambda ctx: ex.engine.load(body.name), estimate_s=5.0)
    if not job.wait(300) or job.status != "done":
        raise RequestError(f"Could not load {body.name!r}: {job.error}", 422)
    return ex.engine.card
