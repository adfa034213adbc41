"""Response schemas: what each route answers (its ``response_model``), bounded like the requests. Payloads
that another module owns the shape of (a model card, a map, a planning or A/B result) are open mappings
beside the fields the page reads."""
from __future__ import annotations

from typing import Annotated, Any, Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, StringConstraints

from server.schemas import (MAX_LOOKS, MAX_SAMPLES, MAX_ZONES, PLANNING_WORLD_MODEL_HELP, Finite, Id,
                            PlanningSettings, PlanningWorldModel, Pose, SamplerSettings, SessionDoc, WorldRef)

LIST = 100_000  # the largest list a response carries (poses, steps, frames of a long trajectory)


class Out(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Open(BaseModel):
    """A payload whose further fields another module owns."""
    model_config = ConfigDict(extra="allow")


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


# --- rollouts, uploads, drive, export -------------------------------------------------------------------
class Meter(Out):
    """The hallucination meter on a rollout (server.meter.MeterReading): each frame's spread over the samples and,
    where the hosted model is calibrated for this many samples, its expected PSNR and the flagged frames."""
    samples: int = Field(..., ge=2, le=MAX_SAMPLES)
    spread_kind: Literal["pixel_std", "latent_std", "coarse_std"]
    spread: list[Finite] = Field(..., max_length=1024)
    expected_psnr: Optional[list[Finite]] = Field(None, max_length=1024,
                                                  description="dB: the calibration curve at each frame's spread")
    flagged: list[int] = Field(default_factory=list, max_length=1024,
                               description="frames whose spread reaches the calibration's threshold: likely "
                                           "hallucinations (the worst quarter of the validation world's frames)")
    threshold: Optional[Finite] = None
    calibrated_on: Optional[str] = Field(None, max_length=512)
    note: Optional[str] = Field(None, max_length=512, description="why there is no expected error, when there is none")


Triple = Annotated[list[Finite], Field(min_length=3, max_length=3)]
FrameRef = Annotated[str, StringConstraints(max_length=4_000_000)]   # an image's URL, or its PNG as a data URI
MAX_FRAMES = LIST   # a rollout's frames (a replay may be a long recorded trajectory)


class StepAction(Out):
    """One prediction's motion: metric (dx, dy [m], dyaw [rad]) from the previous pose, the model's action for it
    (normalised by the spacing), and its turn in degrees."""
    metric: Triple
    action: Triple
    dyaw_deg: Finite


class RolloutMetrics(Out):
    """Per frame, against the truth where there is one (else empty): PSNR [dB], SSIM; with samples >= 2 the
    samples' mean pixel spread."""
    psnr: list[Finite] = Field(..., max_length=MAX_FRAMES)
    ssim: list[Finite] = Field(..., max_length=MAX_FRAMES)
    spread: list[Finite] = Field(..., max_length=MAX_FRAMES)


class RolloutImages(Out):
    """Each frame's image, by kind: URLs (or, ``inline``, the first sample's as data URIs); samples, spread and
    overlay with samples >= 2, truth and diff where there is a truth (absent otherwise)."""
    pred: list[FrameRef] = Field(..., max_length=MAX_FRAMES)
    context: list[FrameRef] = Field(..., max_length=64)
    samples: Optional[list[list[FrameRef]]] = Field(None, max_length=MAX_SAMPLES)
    spread: Optional[list[FrameRef]] = Field(None, max_length=MAX_FRAMES)
    overlay: Optional[list[FrameRef]] = Field(None, max_length=MAX_FRAMES)
    truth: Optional[list[FrameRef]] = Field(None, max_length=MAX_FRAMES)
    diff: Optional[list[FrameRef]] = Field(None, max_length=MAX_FRAMES)


class RolloutTiming(Out):
    compute_ms: Finite = Field(..., ge=0)
    per_prediction_ms: list[Finite] = Field(..., max_length=MAX_FRAMES)
    spacing: Finite = Field(..., gt=0)
    forward_ms_batch1: Finite = Field(..., ge=0)
    request_to_last_frame_ms: Optional[Finite] = Field(None, ge=0, description="a workspace's rollout: its request "
                                                                              "to its last frame, queue included")


class RolloutTruth(Out):
    """What the frames are compared with: ``oracle`` (the map's render; ``map`` for a dataset's), ``recorded``
    (a replay's frames), ``nearest_recorded`` (a mapless dataset: the nearest recorded frame, its distance and
    the frames off the recording's support), or ``none``; a map start adds where the robot got to (``poses``)
    and the predictions that met a wall (``walls``)."""
    kind: Literal["oracle", "recorded", "nearest_recorded", "none"]
    map: Optional[str] = Field(None, max_length=128)
    indices: Optional[list[int]] = Field(None, max_length=MAX_FRAMES)
    distance: Optional[list[Finite]] = Field(None, max_length=MAX_FRAMES)
    support_radius_m: Optional[Finite] = None
    off_support: Optional[list[int]] = Field(None, max_length=MAX_FRAMES)
    poses: Optional[list[Triple]] = Field(None, max_length=MAX_FRAMES)
    walls: Optional[list[int]] = Field(None, max_length=MAX_FRAMES)


class Rollout(Out):
    """A rollout's result (``server.engine.RolloutResult.to_response``): poses, actions, metrics, image URLs (or
    data URIs), the settings it ran with (its seed resolved). Fields a rollout has no value for are left out."""
    id: str = Field(..., max_length=64)
    seed: int = Field(..., ge=0)
    model: str = Field(..., max_length=128)
    source: dict[str, Any] = Field(..., description="where its context came from: {world|dataset|upload: ...}")
    start: Triple
    n_steps: int = Field(..., ge=0)
    n_predictions: int = Field(..., ge=0)
    samples: int = Field(..., ge=1, le=MAX_SAMPLES)
    time_skip: int = Field(..., ge=1)
    settings: SamplerSettings
    poses: list[Triple] = Field(..., max_length=MAX_FRAMES, description="each prediction's pose, from the start")
    step_poses: list[Triple] = Field(..., max_length=MAX_FRAMES, description="each drawn step's pose")
    actions: list[StepAction] = Field(..., max_length=MAX_FRAMES)
    step_actions: list[Triple] = Field(..., max_length=MAX_FRAMES, description="the drawn steps, as asked")
    metrics: RolloutMetrics
    images: RolloutImages
    timing: RolloutTiming
    warning: Optional[str] = Field(..., max_length=8192)
    truth: RolloutTruth
    meter: Optional[Meter]
    frames_sha256: str = Field(..., max_length=64)


class Upload(Out):
    upload_id: Id
    width: int = Field(..., ge=1)
    height: int = Field(..., ge=1)
    warning: str = Field(..., max_length=1024)


class DriveStarted(Out):
    workspace: Id
    pose: list[Finite] = Field(..., min_length=3, max_length=3)
    t: int = Field(..., ge=0)
    step_estimate_s: Finite = Field(..., ge=0, description="seconds a step should take with the hosted model at "
                                    "these settings, from its measured forward and decode")
    live: bool = Field(..., description="steps come fast enough to drive live (server.engine.LIVE_STEP_S); false: "
                                        "each key press waits for its frame")
    note: str = Field(..., max_length=1024, description="what the drive can deliver, in words")


class DriveStepped(Out):
    workspace: Id
    t: int = Field(..., ge=0)
    pose: list[Finite] = Field(..., min_length=3, max_length=3, description="where the robot stands after the step")
    action: list[Finite] = Field(..., min_length=3, max_length=3)
    metric: list[Finite] = Field(..., min_length=3, max_length=3,
                                 description="the motion the robot made (dx, dy [m], dyaw [rad]), what the model was "
                                             "given: the asked step at the world's speed, stopped or slid by walls")
    collided: bool = Field(..., description="the step met a wall, a solid, a pillar or the map's bounds: the robot "
                                            "stopped or slid along it, as a bumper would (nwm.worlds.move)")
    collisions: int = Field(..., ge=0, description="the drive's steps that collided since it started")
    seconds: Finite = Field(..., gt=0, description="the world time the step took: time_shift frames at 4 Hz")
    max_move_m: Finite = Field(..., gt=0, description="the longest move the step's time shift allows at the "
                                                      "world's speed: time_shift x the frame spacing (0.25 m)")
    capped: bool = Field(..., description="the asked move was longer than max_move_m and was cut to it")
    off_support: bool = Field(False, description="a dataset with no map: no frame was recorded near the pose "
                                                 "(server.datasets.SUPPORT_RADIUS_STEPS), so its truth says little")
    metrics: dict[str, int | Finite]
    latency_ms: Finite = Field(..., ge=0)
    compute_ms: Finite = Field(..., ge=0)
    seed: int = Field(..., ge=0)
    frame_png: str = Field(..., max_length=1 << 22, description="base64 PNG")
    truth_png: Optional[str] = Field(None, max_length=1 << 22, description="base64 PNG")


class Exported(Out):
    name: str = Field(..., max_length=80)
    url: str = Field(..., max_length=128)
    bytes: int = Field(..., ge=0)
    media_type: str = Field(..., max_length=32)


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


# --- models, worlds, datasets, planning, A/B --------------------------------------------------------------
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


class DatasetInfo(Out):
    """A configured dataset (``server.datasets.DatasetHost.info``): its splits' sizes, spacing, transform and
    what a rollout's truth is there."""
    name: str = Field(..., max_length=64)
    splits: dict[str, int] = Field(..., max_length=8)
    trajectories: int = Field(..., ge=0)
    metric_waypoint_spacing: Finite = Field(..., gt=0)
    image_transform: str = Field(..., max_length=32)
    has_maps: bool
    truth: str = Field(..., max_length=128)


class DatasetUnavailable(Out):
    """A configured dataset that cannot be read, and why."""
    name: str = Field(..., max_length=64)
    error: str = Field(..., max_length=4096)


class DatasetList(Out):
    datasets: list[Union[DatasetInfo, DatasetUnavailable]] = Field(..., max_length=32)


class MapRef(Out):
    """The embedded-world map a recorded trajectory was driven on."""
    name: str = Field(..., max_length=128)
    family: str = Field(..., max_length=32)
    seed: int = Field(..., ge=0)


class TrajectoryRow(Out):
    name: str = Field(..., max_length=128)
    split: str = Field(..., max_length=64)
    length: int = Field(..., ge=0)
    map: Optional[MapRef]


class TrajectoryPage(Out):
    """A page of a dataset's trajectories (optionally of one split)."""
    dataset: str = Field(..., max_length=64)
    split: Optional[str] = Field(..., max_length=64)
    total: int = Field(..., ge=0)
    offset: int = Field(..., ge=0)
    trajectories: list[TrajectoryRow] = Field(..., max_length=500)


class TrajectoryDetail(Out):
    """One recorded trajectory: its poses, its map (if any) and the URL pattern of its frames."""
    dataset: str = Field(..., max_length=64)
    name: str = Field(..., max_length=128)
    split: str = Field(..., max_length=64)
    length: int = Field(..., ge=0)
    poses: list[Triple] = Field(..., max_length=LIST)
    metric_waypoint_spacing: Finite = Field(..., gt=0)
    map: Optional[MapRef]
    truth: Literal["oracle", "nearest_recorded"]
    frame_url: str = Field(..., max_length=512, description="with {t} for the frame index")


class Presets(Out):
    presets: list[dict[str, Any]] = Field(..., max_length=64)


class PlanningPolicy(Out):
    """The policy whose samples a ranking scores (or CEM starts from): the shipped NoMaD, or the goal-blind
    fallback when none is shipped."""
    name: str = Field(..., max_length=128)
    uses_goal: bool
    fallback: bool


class PlanningAsked(Out):
    """What a ranking or plan was asked, as it ran (its seed resolved): the echo every result starts with."""
    kind: Literal["rank", "plan"]
    world: WorldRef
    start: Triple
    goal: Triple
    seed: int = Field(..., ge=0)
    preset: Optional[str] = Field(..., max_length=64)
    forbidden: list[Annotated[list[Finite], Field(min_length=4, max_length=4)]] = Field(..., max_length=MAX_ZONES)
    forbidden_circles: list[Triple] = Field(..., max_length=MAX_ZONES)
    n: int = Field(..., ge=1)
    horizon: int = Field(..., ge=1)
    world_model: PlanningWorldModel = Field(..., description=f"the one that planned: {PLANNING_WORLD_MODEL_HELP}")
    look_around: list[Finite] = Field(..., max_length=MAX_LOOKS, description="the yaw offsets (rad) its energy "
                                                                             "looked around by, 0 first")
    policy: Optional[PlanningPolicy] = Field(None, description="left out when no policy proposed (CEM from noise)")
    settings: Optional[PlanningSettings] = Field(None, description="as the model ran them")


class Candidate(Out):
    """One candidate path: its energy (null: infinite, a hard constraint broken), the colour the page and the scene
    give it, its poses and steps, and how far its end lies from the goal pose (the truth a map knows)."""
    index: int = Field(..., ge=0)
    energy: Optional[Finite]
    feasible: bool
    colour: list[int] = Field(..., min_length=3, max_length=3)
    violations: int = Field(..., ge=0)
    rank: Optional[int] = Field(None, ge=0, description="a ranking's: its place by energy")
    poses: list[Triple] = Field(..., max_length=LIST)
    steps: list[Triple] = Field(..., max_length=LIST)
    goal_error_m: Finite = Field(..., ge=0)


class CEMIteration(Out):
    index: int = Field(..., ge=0)
    best_energy: Optional[Finite]
    energies: list[Optional[Finite]] = Field(..., max_length=LIST)
    elites: list[int] = Field(..., max_length=LIST)
    feasible: list[bool] = Field(..., max_length=LIST)
    poses: list[list[Triple]] = Field(..., max_length=LIST)


class PlanPath(Out):
    """CEM's plan: its energy, whether it keeps the hard constraints, where it came from, its poses and steps."""
    energy: Optional[Finite]
    feasible: bool
    source: str = Field(..., max_length=64)
    poses: list[Triple] = Field(..., max_length=LIST)
    steps: list[Triple] = Field(..., max_length=LIST)


class PlanningTiming(Out):
    compute_ms: Finite = Field(..., ge=0)


class PlanningOut(PlanningAsked):
    """A ranking (``kind`` rank: ``order``, ``all_rejected``, ``note``) or a CEM plan (``kind`` plan:
    ``iterations``, ``plan``, ``energy_curve``) of ``server.planning_host``: the candidates, the best, energies.
    Fields of the other kind are left out."""
    id: str = Field(..., max_length=64)
    candidates: list[Candidate] = Field(..., max_length=LIST)
    best: int = Field(..., ge=0)
    energy_truth_spearman: Optional[Finite] = Field(..., description="Spearman of energy with the distance to the "
                                                                     "goal over the pool (null: under 3 finite)")
    message: str = Field(..., max_length=4096)
    timing: Optional[PlanningTiming] = None
    order: Optional[list[int]] = Field(None, max_length=LIST)
    all_rejected: Optional[bool] = None
    note: Optional[str] = Field(None, max_length=1024)
    iterations: Optional[list[CEMIteration]] = Field(None, max_length=64)
    plan: Optional[PlanPath] = None
    energy_curve: Optional[list[Optional[Finite]]] = Field(None, max_length=LIST)


class ABOut(Open):
    """An A/B comparison (``server.explorer.ab``): both rollouts, error curves and a summary."""
    id: str = Field(..., max_length=64)


class NavigationPlan(Out):
    """One plan of a navigation: where the robot stood, the route nodes it localised to, the plan's world poses
    and the executed ones, whether each executed step met a wall, and how long the plan took."""
    at: list[Finite] = Field(..., min_length=3, max_length=3)
    closest: int = Field(..., ge=0)
    subgoal: int = Field(..., ge=0)
    distance_frames: Finite
    plan: list[list[Finite]] = Field(..., max_length=64)
    executed: list[list[Finite]] = Field(..., max_length=8)
    collided: list[bool] = Field(..., max_length=8)
    seconds: Finite = Field(..., ge=0)


class NavigationOut(Out):
    """A closed-loop navigation (``server.navigation_host``): the route, every plan, the path driven, the outcome."""
    id: str = Field(..., max_length=64)
    world: dict[str, Any]
    planner: str = Field(..., max_length=32)
    start: list[Finite] = Field(..., min_length=3, max_length=3)
    goal: list[Finite] = Field(..., min_length=3, max_length=3)
    route: list[list[Finite]] = Field(..., max_length=4096, description="the route's nodes (x, y, yaw)")
    shortest_m: Finite = Field(..., ge=0)
    poses: list[list[Finite]] = Field(..., max_length=100_000, description="the start and every executed pose")
    bumped: list[bool] = Field(..., max_length=100_000, description="per executed step: it met a wall")
    plans: list[NavigationPlan] = Field(..., max_length=100_000)
    arrived: bool = Field(..., description="the robot believed it had arrived (else its step budget ran out)")
    budget: int = Field(..., ge=0)
    success: bool = Field(..., description="it ended within success_radius of the goal")
    spl: Finite = Field(..., ge=0, le=1)
    final_error_m: Finite = Field(..., ge=0)
    collisions: int = Field(..., ge=0)
    steps: int = Field(..., ge=0)
    n_plans: int = Field(..., ge=0)
    path_m: Finite = Field(..., ge=0)
    path_over_shortest: Finite = Field(..., ge=0)
    seconds_per_plan: Finite = Field(..., ge=0)
    config: dict[str, Finite]
