"""Jobs: status, queue position and ETA, cancellation, and a progress stream (SSE) that cancels its job
when the client goes away."""
import asyncio

from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse

from server import responses as R
from server.deps import ClosingDep, ExplorerDep, IdPath, job_json, sse
from server.errors import ExplorerError

router = APIRouter(prefix="/api/jobs", tags=["jobs"])


def _job(ex, job_id):
    job = ex.queue.get(job_id)
    if job is None:
        raise ExplorerError(404, f"No job {job_id!r}.")
    return job


@router.get("", response_model=R.QueueState, summary="Queue depth, capacity and counters")
def queue_state(ex: ExplorerDep):
    return {"depth": ex.queue.depth(), "capacity": ex.queue.capacity, "stats": ex.queue.stats}


@router.get("/{job_id}", response_model=R.JobState, summary="A job: status, progress, position, ETA (and its result when done)")
def get_job(job_id: IdPath, ex: ExplorerDep):
    return job_json(ex, _job(ex, job_id))


@router.delete("/{job_id}", response_model=R.Cancelled, summary="Cancel a job")
def cancel_job(job_id: IdPath, ex: ExplorerDep):
    job = _job(ex, job_id)
    ok = ex.queue.cancel(job_id)
    return {"id": job_id, "cancelled": ok, "status": job.status}


@router.get("/{job_id}/events", response_class=StreamingResponse, responses={200: {"content": {"text/event-stream": {}}}}, summary="Server-sent events: queued/started/progress/done; closing the stream "
            "cancels the job unless cancel_on_disconnect=false")
async def job_events(job_id: IdPath, ex: ExplorerDep, closing: ClosingDep, cancel_on_disconnect: bool = Query(True)):
    job = _job(ex, job_id)

    async def stream():
        i, finished = 0, False
        try:
            yield sse({"id": job.id, "status": job.status, "position": ex.queue.position(job),
                       "eta_s": ex.queue.eta_s(job)}, "state")
            while not closing.is_set():
                events = job.events
                while i < len(events):
                    ev = events[i]
                    i += 1
                    if ev["type"] == "queued" or ev["type"] == "progress":
                        ev = {**ev, "position": ex.queue.position(job), "eta_s": ex.queue.eta_s(job)}
                    yield sse(ev, ev["type"])
                if job.done and i >= len(job.events):
                    finished = True
                    yield sse(job_json(ex, job), "result")
                    return
                await asyncio.sleep(0.05)
        finally:
            if not finished and cancel_on_disconnect and not job.done:
                ex.queue.cancel(job.id)

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"cache-control": "no-store", "x-accel-buffering": "no"})
