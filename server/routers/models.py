"""Which model is hosted, its card, and the checkpoint switcher (names are ids, never paths)."""
from typing import Union

from fastapi import APIRouter, Path, Query, Response

from nwm.checkpoints import NAME_PATTERN
from server import responses as R
from server.deps import ExplorerDep, job_response
from server.errors import ExplorerError
from server.schemas import SelectModel

router = APIRouter(prefix="/api/models", tags=["models"])


@router.get("", response_model=R.ModelList, summary="Models this server can host, and the current one")
def list_models(ex: ExplorerDep):
    from server.model_host import available_models
    rows = available_models()
    loaded = set(ex.engine.loaded_names())
    for row in rows:
        row["loaded"] = row["name"] in loaded
    known = {r["name"] for r in rows}
    for name in ex.engine.loaded_names():     # e.g. the --official or --checkpoint model given at start
        if name not in known:
            card = ex.engine.card if name == ex.engine.card.get("name") else ex.engine.extra.get(name)[1]
            rows.append({"name": name, "source": card.get("source", "checkpoint"), "default": False, "loaded": True})
    return {"current": ex.engine.card.get("name"), "models": rows}


@router.get("/current", response_model=R.ModelCard, summary="The model card of the hosted model (config, metrics, warnings)")
def current(ex: ExplorerDep):
    if not ex.engine.card:
        raise ExplorerError(503, "The model is still loading; try again in a few seconds.")
    return ex.engine.card


@router.get("/{name}/card", response_model=R.ModelCard, summary="A model card (config, metrics) without switching to it")
def card(ex: ExplorerDep, name: str = Path(..., pattern=NAME_PATTERN)):
    from server.model_host import ModelUnavailable, card_of
    try:
        return card_of(name, ex.engine.card, {k: v[1] for k, v in ex.engine.extra.items()})
    except ModelUnavailable as e:
        raise ExplorerError(404, f"{e} Available: {sorted(ex.known_models())}.") from None


@router.post("/select", response_model=Union[R.ModelCard, R.JobState],
             summary="Switch the hosted model (in the worker, after the jobs before it): its card once loaded, or "
                     "with wait=false the job at once (202), readiness saying 'switching' until it is ready")
def select(response: Response, body: SelectModel, ex: ExplorerDep, wait: bool = Query(True)):
    job = ex.switch_model(body.name)
    if not wait:
        return job_response(ex, job, response)
    if not job.wait(300) or job.status != "done":
        raise ExplorerError(422, f"Could not load {body.name!r}: {job.error}")
    return ex.engine.card
