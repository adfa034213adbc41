"""The explorer's operations, shared by the HTTP routers and the viser scene (so every feature is
reachable from both), one module per concern: rollout specs (``specs``), workspace edits (``edits``),
live drive (``drive``), A/B (``ab``) and sessions (``sessions``)."""
from __future__ import annotations

import secrets
import time

from server import responses as R
from server.cache import BoundedCache
from server.engine import Engine
from server.explorer.ab import AB
from server.explorer.drive import Drive
from server.explorer.edits import WorkspaceEdits
from server.explorer.sessions import Sessions
from server.explorer.specs import PathSpec, Specs, fresh_seed, path_unit
from server.errors import ExplorerError
from server.jobs import Job, JobQueue
from server.schemas import SamplerSettings
from server.sessions import SessionStore
from server.settings import Settings
from server.workspace import Workspace, Workspaces

MAX_AB_RESULTS = 32

__all__ = ["Explorer", "PathSpec", "fresh_seed", "path_unit"]


class Explorer(Specs, WorkspaceEdits, Drive, AB, Sessions):
    def __init__(self, settings: Settings):
        self.settings = settings
        self.engine = Engine(settings)
        self.queue = JobQueue(settings.queue_size, settings.job_timeout_s, settings.torch_threads,
                              settings.retry_after_s, cache_size=settings.result_cache)
        self.workspaces = Workspaces(factory=self._new_workspace)
        self.sessions = SessionStore(settings.data_path / "sessions")
        self.exports_dir = settings.data_path / "exports"
        self.scene = None            # server.scene.ExplorerScene when viser runs
        self.planner = None          # server.planning_host.PlanningHost when nwm.planning exists
        self.navigation = None       # server.navigation_host.NavigationHost, likewise
        self.ab_results: BoundedCache[str, R.ABOut] = BoundedCache(MAX_AB_RESULTS)
        self.started = time.time()
        self.instance = secrets.token_hex(6)   # a page that sees another one knows this process restarted

    def start(self) -> None:
        self.queue.start(init=self.engine.load)

    def stop(self) -> None:
        self.queue.stop()

    @property
    def ready(self) -> bool:
        """The model is loaded, the worker runs, and no switch of the hosted model is under way."""
        return (self.queue.ready.is_set() and self.engine.wm is not None and self.queue.alive
                and self.engine.switching is None)

    def switch_model(self, name: str) -> Job:
        """Host the model ``name``, loaded in the worker after the jobs queued before it. Until it is ready,
        readiness says so (phase "switching") and new jobs wait for it, as they do at start-up; every workspace
        hears "model_switching" now and "model" once it is over."""
        self.check_model(name)
        if self.engine.switching is not None:
            raise ExplorerError(409, f"Already switching to {self.engine.switching[0]}; wait until it is ready.")

        def load(ctx) -> None:
            try:
                self.engine.load(name)
            finally:
                self.engine.switching = None
                for ws in self.workspaces.all():
                    ws.emit("model", name=self.engine.card.get("name"))

        self.engine.switching = (name, time.monotonic())
        try:
            job = self.queue.submit("load_model", load, estimate_s=5.0)
        except Exception:
            self.engine.switching = None
            raise
        for ws in self.workspaces.all():
            ws.emit("model_switching", name=name)
        return job

    def _new_workspace(self, wid: str) -> Workspace:
        ws = Workspace(wid, settings=SamplerSettings(sampler=self.settings.default_sampler,
                                                     steps=self.settings.default_sampler_steps))
        self.place_start(ws, seed=0)
        return ws
