"""Per-client state: one workspace per browser tab (or per bare viser client).

A workspace holds the map, the start pose, the drawn waypoints, the knobs, the last rollout and the
live-drive state; it keeps an append-only event list that the page follows over SSE
(``/api/workspaces/{id}/events``) and notifies the viser scene of every change.
"""
from __future__ import annotations

import itertools
import re
import secrets
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Optional

import numpy as np

from server.cache import BoundedCache
from server.errors import ExplorerError
from server.schemas import ID_PATTERN, DatasetRef, DatasetSource, SamplerSettings, Source, UploadSource, WorldSource

if TYPE_CHECKING:
    from server.engine import DriveState

WS_ID = re.compile(ID_PATTERN)
MAX_EVENTS = 500


@dataclass
class Workspace:
    id: str
    family: str = "rooms"
    seed: int = 0
    start: np.ndarray = field(default_factory=lambda: np.zeros(3))
    waypoints: list = field(default_factory=list)
    speed: float = 1.0
    settings: SamplerSettings = field(default_factory=SamplerSettings)
    upload_id: Optional[str] = None
    use_upload: bool = False
    dataset: Optional[DatasetRef] = None               # a dataset start frame
    goal: Optional[np.ndarray] = None
    forbidden: list = field(default_factory=list)      # [xmin, ymin, xmax, ymax] rects
    circles: list = field(default_factory=list)        # [cx, cy, radius] round forbidden zones
    preset: Optional[str] = None
    rollout_id: Optional[str] = None
    rank_id: Optional[str] = None
    plan_id: Optional[str] = None
    frame: int = 0
    job_id: Optional[str] = None
    drive: Optional[DriveState] = None
    viser_clients: set = field(default_factory=set)
    events: list = field(default_factory=list)
    touched: float = field(default_factory=time.time)
    _seq: object = field(default_factory=itertools.count)
    lock: threading.RLock = field(default_factory=threading.RLock)
    listeners: list = field(default_factory=list)
    wakers: list = field(default_factory=list)         # one per following page: told of each new event

    @property
    def pages(self) -> int:
        """Pages following the events (open event streams)."""
        return len(self.wakers)

    @contextmanager
    def followed(self, wake: Callable[[], None]):
        """A page follows this workspace's events for as long as the block runs; ``wake()`` is called (from the
        emitting thread) after each new event."""
        with self.lock:
            self.wakers.append(wake)
        try:
            yield
        finally:
            with self.lock:
                self.wakers.remove(wake)

    def emit(self, kind: str, /, **data) -> None:
        with self.lock:
            self.events.append({"seq": next(self._seq), "type": kind, "t": round(time.time(), 3), **data})
            if len(self.events) > MAX_EVENTS:
                del self.events[: len(self.events) - MAX_EVENTS]
            self.touched = time.time()
            wakers = list(self.wakers)
        for wake in wakers:
            wake()
        for cb in list(self.listeners):
            try:
                cb(self, kind, data)
            except Exception:  # noqa: BLE001 - a broken view must not break the workspace
                import logging
                logging.getLogger("nwm.server").exception("workspace listener failed")

    @property
    def source(self) -> Source:
        if self.use_upload and self.upload_id:
            return UploadSource(upload_id=self.upload_id)
        if self.dataset:
            return DatasetSource(name=self.dataset.name, traj=self.dataset.traj, t=self.dataset.t)
        return WorldSource(family=self.family, seed=int(self.seed))

    def dataset_json(self) -> Optional[dict]:
        return None if self.dataset is None else self.dataset.model_dump(exclude={"replay"})

    def to_json(self) -> dict:
        with self.lock:
            return {
                "id": self.id, "world": {"family": self.family, "seed": int(self.seed)},
                "start": {"x": float(self.start[0]), "y": float(self.start[1]), "yaw": float(self.start[2])},
                "waypoints": [list(map(float, w)) for w in self.waypoints], "speed": self.speed,
                "settings": self.settings.model_dump(), "upload_id": self.upload_id, "use_upload": self.use_upload,
                "dataset": self.dataset_json(),
                "goal": None if self.goal is None else list(map(float, self.goal)),
                "forbidden": [list(map(float, r)) for r in self.forbidden], "preset": self.preset,
                "circles": [list(map(float, c)) for c in self.circles],
                "rollout_id": self.rollout_id, "rank_id": self.rank_id, "plan_id": self.plan_id,
                "frame": self.frame, "job_id": self.job_id, "viser_clients": sorted(self.viser_clients),
                "pages": self.pages,
                "drive": None if self.drive is None else {"pose": list(map(float, self.drive.pose)),
                                                           "t": self.drive.t},
                "last_event": self.events[-1]["seq"] if self.events else -1,
            }


class Workspaces:
    """All workspaces (bounded: the least recently touched are dropped)."""

    def __init__(self, capacity: int = 128, factory: Callable[[str], Workspace] | None = None):
        self._items: BoundedCache[str, Workspace] = BoundedCache(capacity)
        self.factory = factory or (lambda wid: Workspace(wid))

    @staticmethod
    def valid(wid: str) -> bool:
        return isinstance(wid, str) and bool(WS_ID.match(wid))

    def get(self, wid: str) -> Workspace:
        """The workspace ``wid``, made on first use."""
        if not self.valid(wid):
            raise ExplorerError(400, f"workspace id {wid!r} is not valid: 1-64 letters, digits, '-' or '_'")
        return self._items.get_or_create(wid, self.factory)

    def new_id(self) -> str:
        return "ws-" + secrets.token_hex(6)

    def all(self) -> list[Workspace]:
        return self._items.values()
