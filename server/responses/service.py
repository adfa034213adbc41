"""The service's own answers: health, readiness, options and auth; workspaces, paths and jobs; sessions; models
(the card), worlds and maps."""
from __future__ import annotations

from typing import Any, Literal, Optional

from pydantic import Field

from server.responses.base import LIST, Open, Out
from server.schemas import MAX_ZONES, Finite, Id, Pose, SamplerSettings, SessionDoc, WorldRef


# --- health, options, auth ----------------------------------------------------------------------------
class Health(Out):
    status: Literal["ok"]
    uptime_s: Finite = Field(..., ge=0)
    instance: str = Field(..., max_length=32, description="this server process's id: another one after a restart "
                                                           "(a page then knows the server no longer holds its state)")


# The model host's phases, in the order it goes through them (server.model_host.readiness).
Phase = Literal["loading", "warming_up", "measuring", "ready", "switching", "failed", "stopped"]


class Ready(Out):
    ready: bool
    phase: Phase = Field(
        ..., description="the model host's start-up: loading the weights, warming up (one prediction), measuring its "
                         "speed, then ready; switching while another model is loaded (server.model_host.readiness)")
    message: str = Field(..., max_length=4096, description="the phase in words, for the page and the scene")
    warm_up_batches: list[int] = Field(default_factory=list, max_length=8,
                                       description="the batch sizes the warm-up before ready runs (eager)")
    warm_ups_done: int = Field(0, ge=0, le=8, description="warm-up predictions finished")
    elapsed_s: float = Field(0.0, ge=0.0, description="seconds into the warm-up")
    speeding_up: int = Field(0, ge=0, le=16, description="once ready, with compile on: graphs still being built "
                             "in the background (the model runs eager until each is built; the card's speed.pending)")
    retry_after_s: int = Field(..., ge=1, le=600, description="when to ask again while not ready")
    model: Optional[str] = Field(None, max_length=128)
    worker_alive: bool
    queue_depth: int = Field(..., ge=0)
    queue_capacity: int = Field(..., ge=1)
    stats: dict[str, int]
    viser: bool
    planning: bool
    error: Optional[str] = Field(None, max_length=4096)


class SamplerDefaults(Out):
    sampler: str = Field(..., max_length=32)
    steps: int = Field(..., ge=2, le=1000)


class Limit(Out):
    """The values one numeric field accepts: the request schema's bounds, tightened by the server's caps."""
    label: str = Field(..., max_length=40, description="the field's name in words")
    minimum: Finite
    maximum: Finite
    integer: bool = Field(..., description="a whole number")


class Options(Out):
    samplers: list[str] = Field(..., max_length=32)
    timestep_spacings: list[str] = Field(..., max_length=32)
    feedback_modes: list[str] = Field(..., max_length=32)
    world_models: list[str] = Field(..., max_length=8, description="what a planner may roll out with")
    families: list[str] = Field(..., max_length=32)
    defaults: SamplerDefaults
    limits: dict[str, Limit] = Field(..., max_length=32, description="field -> the values it accepts "
                                                                      "(server.limits.request_limits)")


class AuthState(Out):
    token_required: bool = False
    authorised: bool


# --- workspaces, paths, jobs --------------------------------------------------------------------------
class DriveAt(Out):
    pose: list[Finite] = Field(..., min_length=3, max_length=3)
    t: int = Field(..., ge=0)


class DatasetFrame(Out):
    name: str = Field(..., max_length=64)
    traj: str = Field(..., max_length=128)
    t: int = Field(..., ge=0)


class WorkspaceState(Out):
    """A workspace as the page and the scene draw it."""
    id: Id
    world: WorldRef
    start: Pose
    waypoints: list[list[Finite]] = Field(..., max_length=LIST, description="drawn, or a replay's or a plan's path")
    speed: Finite
    settings: SamplerSettings
    upload_id: Optional[Id]
    use_upload: bool
    dataset: Optional[DatasetFrame]
    goal: Optional[list[Finite]] = Field(None, max_length=3)
    forbidden: list[list[Finite]] = Field(..., max_length=MAX_ZONES)
    preset: Optional[str] = Field(None, max_length=40)
    circles: list[list[Finite]] = Field(..., max_length=MAX_ZONES)
    rollout_id: Optional[str] = Field(None, max_length=64)
    rank_id: Optional[str] = Field(None, max_length=64)
    plan_id: Optional[str] = Field(None, max_length=64)
    frame: int = Field(..., ge=0)
    job_id: Optional[str] = Field(None, max_length=64)
    viser_clients: list[int] = Field(..., max_length=1024)
    pages: int = Field(0, ge=0, description="pages following the workspace's events (open event streams)")
    drive: Optional[DriveAt]
    last_event: int = Field(..., ge=-1)


class FrameAt(Out):
    frame: int = Field(..., ge=0)


class Shown(Out):
    rollout_id: str = Field(..., max_length=64)


class Resampled(Out):
    spacing: Finite = Field(..., gt=0)
    step_length: Finite = Field(..., gt=0)
    steps: list[list[Finite]] = Field(..., max_length=LIST)
    poses: list[list[Finite]] = Field(..., max_length=LIST)
    actions: list[list[Finite]] = Field(..., max_length=LIST)


class JobState(Out):
    """A job: 202 while it waits or runs, 200 with its result when done, its error status otherwise."""
    id: str = Field(..., max_length=64)
    kind: str = Field(..., max_length=32)
    status: Literal["queued", "running", "done", "error", "cancelled", "timeout"]
    progress: Finite = Field(..., ge=0, le=1)
    message: str = Field(..., max_length=4096)
    error: Optional[str] = Field(None, max_length=8192)
    cached: bool
    created: Finite
    started: Optional[Finite]
    finished: Optional[Finite]
    elapsed_s: Optional[Finite]
    position: int = Field(..., ge=0)
    eta_s: Finite = Field(..., ge=0)
    events: str = Field(..., max_length=128)
    result: Optional[dict[str, Any]] = None
    detail: Optional[str] = Field(None, max_length=8192)


class QueueState(Out):
    depth: int = Field(..., ge=0)
    capacity: int = Field(..., ge=1)
    stats: dict[str, int]


class Cancelled(Out):
    id: str = Field(..., max_length=64)
    cancelled: bool
    status: str = Field(..., max_length=16)


# --- sessions -------------------------------------------------------------------------------------------
class SessionRow(Out):
    id: str = Field(..., max_length=16)
    name: str = Field(..., max_length=120)
    model: str = Field(..., max_length=128)
    created: Finite
    steps: int = Field(..., ge=0)
    seed: int = Field(..., ge=0)
    world: Optional[WorldRef]
    frame: int = Field(..., ge=0)


class SessionList(Out):
    sessions: list[SessionRow] = Field(..., max_length=200)


class SessionImported(Out):
    id: str = Field(..., max_length=16)
    url: str = Field(..., max_length=128)


class SessionSaved(SessionImported):
    session: SessionDoc


class SessionValid(Out):
    valid: bool
    session: SessionDoc


class Deleted(Out):
    deleted: bool


# --- models, worlds ----------------------------------------------------------------------------------------
class CardStep(Out):
    """One stage of a model's training, and where the card read it (the manifest, or card.yaml's words)."""
    stage: str = Field(..., max_length=40)
    steps: str = Field(..., max_length=40, description="e.g. '39,000 → 47,000'")
    what: str = Field(..., max_length=400)
    note: Optional[str] = Field(None, max_length=400)
    source: str = Field(..., max_length=200)


class CardBaseline(Out):
    name: str = Field(..., max_length=160)
    value: Finite
    se: Optional[Finite] = Field(None, ge=0)


class CardDifference(Out):
    """The figure less its baseline: mean, standard error and 95 % interval (paired where the record pairs them)."""
    mean: Finite
    se: Optional[Finite] = Field(None, ge=0)
    lo: Optional[Finite] = None
    hi: Optional[Finite] = None
    n: Optional[int] = Field(None, ge=1)
    paired: bool


class CardInterval(Out):
    lo: Finite
    hi: Finite
    level: Finite = Field(..., gt=0, lt=1)
    kind: str = Field(..., max_length=40)


class CardFigure(Out):
    """A headline figure of a model card (``server.card``): its value, its baseline, the interval, in words."""
    name: str = Field(..., max_length=160)
    value: Finite
    unit: str = Field(..., max_length=40)
    se: Optional[Finite] = Field(None, ge=0, description="the value's standard error, where the record has one")
    interval: Optional[CardInterval] = Field(None, description="the value's own 95 % interval (proportions)")
    n: Optional[int] = Field(None, ge=1, description="examples behind it")
    baseline: Optional[CardBaseline] = None
    difference: Optional[CardDifference] = None
    verdict: Literal["better", "worse", "within error", "no interval"]
    said: str = Field(..., max_length=400, description="the figure in one line")
    source: str = Field(..., max_length=300, description="the record and key it was read from")


class CardLimit(Out):
    text: str = Field(..., max_length=400)
    source: str = Field(..., max_length=200)


class CardRecord(Out):
    path: str = Field(..., max_length=200)
    what: str = Field(..., max_length=300)
    used: bool
    why: Optional[str] = Field(None, max_length=200, description="why a named record was not used")


class ModelCard(Open):
    """A model card (``server.model_host``, ``server.card``): what the model is (summary), its lineage, its
    headline figures, what it cannot do (limits) and the records they came from, beside the raw record
    (``metrics``, as the checkpoint ships it), the config and warnings. A section with nothing to show says why
    (``lineage_note``, ``headline_note``)."""
    name: Optional[str] = Field(None, max_length=128)
    summary: str = Field(..., min_length=1, max_length=600)
    lineage: list[CardStep] = Field(..., max_length=12)
    lineage_note: Optional[str] = Field(None, max_length=400)
    headline: list[CardFigure] = Field(..., max_length=10)
    headline_note: Optional[str] = Field(None, max_length=400)
    limits: list[CardLimit] = Field(..., min_length=1, max_length=12)
    records: list[CardRecord] = Field(default_factory=list, max_length=8)


class ModelRow(Out):
    name: str = Field(..., max_length=128)
    source: str = Field(..., max_length=32)
    default: bool
    loaded: bool


class ModelList(Out):
    current: Optional[str] = Field(None, max_length=128)
    models: list[ModelRow] = Field(..., max_length=256)


class Worlds(Out):
    families: list[str] = Field(..., max_length=32)
    train_seeds: list[int] = Field(..., min_length=2, max_length=2)
    heldout_seeds: list[int] = Field(..., min_length=2, max_length=2)
    camera: dict[str, Any]
    fps: Finite
    metric_waypoint_spacing: Finite


class WorldMapOut(Open):
    """A map (``nwm.worlds.maps.WorldMap.to_dict``) and its split."""
    name: str = Field(..., max_length=128)
    family: str = Field(..., max_length=32)
    seed: int = Field(..., ge=0)
    split: str = Field(..., max_length=16)


class Frames(Out):
    frames: list[str] = Field(..., max_length=512, description="base64 PNGs")
    size: int = Field(..., ge=16, le=256)
