"""Liveness and readiness."""
import time

from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse

from server import responses as R
from server.deps import ExplorerDep
from server.model_host import readiness

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health", response_model=R.Health, summary="Liveness: the process answers")
def health(ex: ExplorerDep):
    return {"status": "ok", "uptime_s": round(time.time() - ex.started, 1), "instance": ex.instance}


@router.get("/ready", response_model=R.Ready, summary="Readiness: the model is loaded and the worker runs (503 + Retry-After while not)")
def ready(ex: ExplorerDep, probe: bool = Query(True, description=(
        "false: the same state answered 200 while not ready, for a page that polls it (each 503 is an error in "
        "its console); a probe (a load balancer, a service manager) keeps the 503"))):
    state = readiness(ex.engine, ex.queue, ex.settings)
    body = {"ready": ex.ready, "phase": state.phase, "message": state.message,
            "warm_up_batches": list(state.batch_sizes), "warm_ups_done": state.warm_ups_done,
            "elapsed_s": state.elapsed_s, "speeding_up": state.speeding_up,
            "retry_after_s": ex.settings.retry_after_s,
            "model": ex.engine.card.get("name"), "worker_alive": ex.queue.alive,
            "queue_depth": ex.queue.depth(), "queue_capacity": ex.queue.capacity, "stats": ex.queue.stats,
            "viser": ex.scene is not None, "planning": ex.planner is not None, "error": ex.queue.init_error}
    if ex.ready or not probe:
        return body
    return JSONResponse(body, status_code=503, headers={"Retry-After": str(ex.settings.retry_after_s)})
