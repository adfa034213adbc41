"""Live drive: one prediction per step from the workspace's current pose (keys I/J/K/L on the page, the
scene's drive buttons). A step moves at the world's speed (k frames of spacing in k / 4 s) and, in a world, stops at
walls or slides along them (``Engine.drive_step``); the drive counts its collisions."""
from __future__ import annotations

import time
import numpy as np

from server.engine import DriveFrame
from server.errors import ExplorerError
from server.explorer.specs import fresh_seed
from server.jobs import Job
from server.workspace import Workspace


def _finished(job: Job, wait_s: float, what: str):
    if not job.wait(wait_s) or job.status != "done":
        raise ExplorerError(job.error_status or 422, job.error or f"{what} did not finish in time")
    return job.result


class Drive:
    """The explorer's live drive (a mixin of :class:`server.explorer.Explorer`)."""

    def drive_reset(self, ws: Workspace, wait_s: float = 60.0) -> list[float]:
        """Start driving from the workspace's start pose; returns that pose."""
        source, start = ws.source, ws.start.copy()
        job = self.queue.submit("drive_reset", lambda ctx: self.engine.drive_reset(source, start), owner=ws.id,
                                estimate_s=0.05)
        state = _finished(job, wait_s, "drive reset")
        with ws.lock:
            ws.drive = state
        ws.emit("drive", t=0, pose=start.tolist())
        return start.tolist()

    def drive_step(self, ws: Workspace, dx: float, dy: float, dyaw_deg: float, k: int,
                   wait_s: float = 60.0) -> DriveFrame:
        t0 = time.perf_counter()
        if ws.drive is None:
            self.drive_reset(ws, wait_s)
        state, settings = ws.drive, ws.settings
        if settings.seed is None and state.seed is None:
            state.seed = fresh_seed()
        seed = settings.seed if settings.seed is not None else state.seed
        delta = np.array([dx, dy, np.radians(dyaw_deg)], np.float64)
        job = self.queue.submit("drive", lambda ctx: self.engine.drive_step(state, delta, k, settings, seed),
                                owner=ws.id, estimate_s=self.engine.cost_s(1, settings.steps, 1))
        frame = _finished(job, wait_s, "drive step")
        frame.latency_ms, frame.seed = round((time.perf_counter() - t0) * 1000, 2), int(seed)
        state.last = frame
        ws.emit("drive", t=frame.t, pose=frame.pose, latency_ms=frame.latency_ms, metrics=frame.metrics,
                action=frame.action, metric=frame.metric, collided=frame.collided, collisions=frame.collisions)
        return frame
