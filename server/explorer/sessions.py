"""Saved sessions: a rollout as a document (start, actions, seed, settings) that replays exactly, and
opening one into a workspace."""
from __future__ import annotations

import time
from typing import Optional

import numpy as np

from server import paths
from server.engine import RolloutSpec
from server.errors import ExplorerError
from server.explorer.edits import MAP_FAMILIES
from server.explorer.specs import PathSpec
from server.jobs import Job
from server.schemas import DatasetRef, Pose, SamplerSettings, SessionDoc, SessionSettings
from server.workspace import Workspace


class Sessions:
    """The explorer's sessions (a mixin of :class:`server.explorer.Explorer`)."""

    def session_of(self, rollout_id: str, name: str = "session", frame: int = 0,
                   ws: Optional[Workspace] = None) -> SessionDoc:
        result = self.engine.results.get(rollout_id)
        if result is None:
            raise ExplorerError(404, f"No rollout {rollout_id!r} (results are kept in memory, the most recent "
                                     f"{self.settings.result_cache}); run it again.")
        spec = result.spec
        src = spec.source.to_json()
        settings = SessionSettings(sampler=spec.sampler, steps=spec.sampler_steps,
                                   timestep_spacing=result.timestep_spacing, time_skip=spec.time_skip,
                                   block=spec.block, feedback=spec.feedback, samples=spec.samples, seed=spec.seed)
        return SessionDoc(name=name, model=spec.model, world=src.get("world"), upload_id=src.get("upload_id"),
                          dataset=src.get("dataset"), start=Pose(x=spec.start[0], y=spec.start[1], yaw=spec.start[2]),
                          actions=[tuple(s) for s in spec.steps],
                          waypoints=[tuple(w) for w in ws.waypoints] if ws is not None and ws.waypoints else None,
                          settings=settings, frame=min(frame, result.n_pred - 1), created=time.time(),
                          frames_sha256=result.frames_digest())

    def spec_of_session(self, doc: SessionDoc) -> RolloutSpec:
        if doc.model != self.model_name():
            raise ExplorerError(409, f"session was made with model {doc.model!r} but this server hosts "
                                     f"{self.model_name()!r}; select that model first (POST /api/models/select).")
        path = PathSpec(source=doc.source, start=doc.start.as_list(), actions=[list(a) for a in doc.actions])
        return self.spec_from(path, SamplerSettings(**doc.settings.model_dump()))

    def open_session(self, ws: Workspace, doc: SessionDoc) -> Job:
        spec = self.spec_of_session(doc)
        with ws.lock:
            if doc.world:
                ws.family, ws.seed, ws.use_upload, ws.dataset = doc.world.family, doc.world.seed, False, None
            elif doc.dataset:
                ws.use_upload = False
                ws.dataset = DatasetRef(name=doc.dataset.name, traj=doc.dataset.traj, t=doc.dataset.t)
                world = self.engine.datasets.world_of(ws.dataset)
                if world is not None and world.family in MAP_FAMILIES:
                    ws.family, ws.seed = world.family, int(world.seed)
            else:
                ws.upload_id, ws.use_upload = doc.upload_id, True
            ws.start = np.asarray(spec.start, np.float64)
            ws.waypoints = [list(w) for w in doc.waypoints] if doc.waypoints else \
                [list(p[:2]) for p in paths.steps_to_poses(spec.start, spec.steps)]
            ws.speed = doc.speed
            # the session's knobs, but not its seed: the replay carries that; the rollouts after it get fresh ones
            ws.settings = SamplerSettings(**{**doc.settings.model_dump(), "seed": None})
        ws.emit("world", family=ws.family, seed=ws.seed)
        return self.run_for_workspace(ws, spec, seeded=True, frame=doc.frame)
