"""Saved sessions: JSON documents (start, actions, seed, settings) that replay exactly.

Files live in ``<data_dir>/sessions/<id>.json``; ids are generated here and validated on every use
(never paths); writes go to a temp file that is renamed over the target; documents are validated
against ``schemas.SessionDoc`` on load.
"""
from __future__ import annotations

import json
import re
import secrets
import time
from pathlib import Path

from pydantic import ValidationError

from nwm.data import actions as A
from nwm.data.trajectory_folder import atomic_write_bytes
from server.schemas import Circle, Pose, Rect, SessionDoc
from server.errors import ExplorerError

SESSION_ID = re.compile(r"^s-[0-9a-f]{12}$")
MAX_SESSION_BYTES = 1 << 20


class SessionStore:
    def __init__(self, root: Path):
        self.root = Path(root)

    def _path(self, sid: str) -> Path:
        if not isinstance(sid, str) or not SESSION_ID.match(sid):
            raise ExplorerError(400, f"session id {sid!r} is not valid: ids look like 's-' + 12 hex digits "
                               "(they are ids, never paths).")
        return self.root / f"{sid}.json"

    def save(self, doc: SessionDoc) -> str:
        sid = "s-" + secrets.token_hex(6)
        if not doc.created:
            doc = doc.model_copy(update={"created": time.time()})
        atomic_write_bytes(self._path(sid), doc.model_dump_json(indent=1).encode())
        return sid

    def load(self, sid: str) -> SessionDoc:
        path = self._path(sid)
        if not path.is_file():
            raise ExplorerError(404, f"No saved session {sid!r}.")
        raw = path.read_bytes()
        if len(raw) > MAX_SESSION_BYTES:
            raise ExplorerError(422, f"session {sid} is larger than {MAX_SESSION_BYTES} bytes; refusing it.")
        return self.parse(raw, sid)

    @staticmethod
    def parse(raw: bytes | str, what: str = "session") -> SessionDoc:
        try:
            data = json.loads(raw)
        except (ValueError, UnicodeDecodeError) as e:
            raise ExplorerError(422, f"{what} is not valid JSON: {e}") from None
        if not isinstance(data, dict):
            raise ExplorerError(422, f"{what} must be a JSON object")
        try:
            return SessionDoc(**data)
        except ValidationError as e:
            msgs = "; ".join(f"{'.'.join(map(str, err['loc']))}: {err['msg']}" for err in e.errors()[:8])
            raise ExplorerError(422, f"{what} is not a valid session: {msgs}") from None

    def list(self, limit: int = 200) -> list[dict]:
        if not self.root.is_dir():
            return []
        rows = []
        for path in sorted(self.root.glob("s-*.json"), key=lambda p: p.stat().st_mtime, reverse=True)[:limit]:
            sid = path.stem
            if not SESSION_ID.match(sid):
                continue
            try:
                doc = self.load(sid)
            except ExplorerError:
                continue
            rows.append({"id": sid, "name": doc.name, "model": doc.model, "created": doc.created,
                         "steps": len(doc.actions), "seed": doc.settings.seed,
                         "world": doc.world.model_dump() if doc.world else None, "frame": doc.frame})
        return rows

    def delete(self, sid: str) -> bool:
        path = self._path(sid)
        if path.is_file():
            path.unlink()
            return True
        return False


def with_goal_and_zones(doc: SessionDoc, ws) -> SessionDoc:
    """``doc`` carrying the planning goal and the forbidden zones of the workspace it is saved from."""
    with ws.lock:
        goal = None if ws.goal is None else Pose(x=ws.goal[0], y=ws.goal[1], yaw=float(A.wrap_angle(ws.goal[2])))
        rects = [Rect(xmin=r[0], ymin=r[1], xmax=r[2], ymax=r[3]) for r in ws.forbidden]
        circles = [Circle(x=c[0], y=c[1], radius=c[2]) for c in ws.circles]
    return doc.model_copy(update={"goal": goal, "forbidden": rects, "circles": circles})


def restore_goal_and_zones(explorer, ws, doc: SessionDoc) -> None:
    """Give the workspace a session opens into the session's goal (none when it was saved without one) and its
    zones."""
    explorer.set_goal(ws, None if doc.goal is None else doc.goal.as_list())
    explorer.set_forbidden(ws, [[r.xmin, r.ymin, r.xmax, r.ymax] for r in doc.forbidden],
                           [[c.x, c.y, c.radius] for c in doc.circles])
