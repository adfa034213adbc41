"""Saved sessions: JSON (start, actions, seed, settings) that replays exactly; ids, never paths."""
import asyncio

from fastapi import APIRouter, Query, Request, Response

from server import responses as R
from server.deps import ExplorerDep, IdPath, job_response
from server.errors import ExplorerError
from server.schemas import ID_PATTERN, SaveSession, SessionDoc
from server.sessions import SessionStore, restore_goal_and_zones, with_goal_and_zones

router = APIRouter(prefix="/api/sessions", tags=["sessions"])


@router.get("", response_model=R.SessionList, summary="Saved sessions, newest first")
def list_sessions(ex: ExplorerDep):
    return {"sessions": ex.sessions.list()}


@router.post("", response_model=R.SessionSaved, summary="Save a rollout as a session (atomic write); returns its id and URL")
def save_session(body: SaveSession, ex: ExplorerDep, workspace: str | None = Query(None, pattern=ID_PATTERN)):
    ws = ex.workspaces.get(workspace) if workspace else None
    doc = ex.session_of(body.rollout_id, body.name, body.frame, ws)
    if ws is not None:
        doc = with_goal_and_zones(doc, ws)
    sid = ex.sessions.save(doc)
    if ws is not None:
        ws.emit("session_saved", session_id=sid)
    return {"id": sid, "url": f"/?session={sid}&frame={doc.frame}", "session": doc.model_dump()}


@router.post("/validate", response_model=R.SessionValid, summary="Validate a session document (as uploaded) without saving it")
async def validate(request: Request):
    raw = await request.body()
    if len(raw) > (1 << 20):
        raise ExplorerError(413, "session documents are at most 1 MiB")
    doc = SessionStore.parse(raw, "the uploaded session")
    return {"valid": True, "session": doc.model_dump()}


@router.post("/import", response_model=R.SessionImported, summary="Validate and save an uploaded session document")
async def import_session(request: Request, ex: ExplorerDep):
    raw = await request.body()
    if len(raw) > (1 << 20):
        raise ExplorerError(413, "session documents are at most 1 MiB")
    doc = SessionStore.parse(raw, "the uploaded session")
    sid = ex.sessions.save(doc)
    return {"id": sid, "url": f"/?session={sid}&frame={doc.frame}"}


@router.get("/{sid}", response_model=SessionDoc, summary="A saved session document")
def get_session(sid: IdPath, ex: ExplorerDep):
    return ex.sessions.load(sid).model_dump()


@router.delete("/{sid}", response_model=R.Deleted, summary="Delete a saved session")
def delete_session(sid: IdPath, ex: ExplorerDep):
    return {"deleted": ex.sessions.delete(sid)}


@router.post("/{sid}/replay", response_model=R.JobState, summary="Replay a session (same frames); into a workspace if given")
async def replay(response: Response,
                 sid: IdPath, ex: ExplorerDep, workspace: str | None = Query(None, pattern=ID_PATTERN),
                 wait: bool = Query(False), wait_s: float = Query(60, ge=0, le=600)):
    doc: SessionDoc = ex.sessions.load(sid)
    if workspace:
        ws = ex.workspaces.get(workspace)
        job = await asyncio.to_thread(ex.open_session, ws, doc)
        restore_goal_and_zones(ex, ws, doc)
    else:
        job = ex.submit_rollout(ex.spec_of_session(doc), seeded=True)
    if wait:
        await asyncio.to_thread(job.wait, wait_s)
        if job.status == "done":
            ex.result_of(job)
    return job_response(ex, job, response)
