"""Request and response schemas: every field bounded (finite floats, bounded lists, enums, ids)."""
from __future__ import annotations

import math
from typing import Annotated, Literal, Optional, Union

from pydantic import (AfterValidator, BaseModel, ConfigDict, Field, Strict, StringConstraints, computed_field,
                      field_validator, model_validator)
from nwm.checkpoints import NAME_PATTERN
from nwm.planning.cem import FIRST_POPULATIONS, PARAMETERISATIONS
from nwm.planning.energy import look_around_offsets
from nwm.diffusion import DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS, SAMPLERS, TIMESTEP_SPACINGS
from nwm.world_model import FEEDBACK_MODES
from nwm.worlds.maps import FAMILIES
from server.paths import wall_warning

ID_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"
PLAN_ID_PATTERN = r"^p-[0-9a-f]{12}$"   # a ranking's or a plan's id (server.planning_host)
Id = Annotated[str, StringConstraints(pattern=ID_PATTERN)]
ModelName = Annotated[str, StringConstraints(pattern=NAME_PATTERN)]
Coord = Annotated[float, Field(ge=-1000.0, le=1000.0, allow_inf_nan=False, description="metres")]
Yaw = Annotated[float, Field(ge=-4 * math.pi, le=4 * math.pi, allow_inf_nan=False, description="radians")]
StepLen = Annotated[float, Field(ge=-5.0, le=5.0, allow_inf_nan=False, description="metres per step")]
StepYaw = Annotated[float, Field(ge=-math.pi, le=math.pi, allow_inf_nan=False, description="radians per step")]
LookYaw = Annotated[float, Field(ge=-math.pi, le=math.pi, allow_inf_nan=False, description="radians")]
# Strict: a JSON number (integers too), never a boolean coerced to 1.0.
Speed = Annotated[float, Strict(), Field(ge=0.1, le=4.0, allow_inf_nan=False,
                                         description="x metric_waypoint_spacing per frame")]
Family = Literal[FAMILIES]
SamplerKind = Literal[SAMPLERS]
TimestepSpacing = Literal[TIMESTEP_SPACINGS]
Feedback = Literal[FEEDBACK_MODES]
# What rolls a planner's candidates out: the learned model, or the oracle (nwm.planning.oracle).
PlanningWorldModel = Literal["model", "oracle"]
PLANNING_WORLD_MODEL_HELP = (
    "what rolls each candidate out: 'model', the learned world model, or 'oracle', the map's renderer drawing "
    "the true view at each pose the candidate reaches (nwm.planning.oracle: a perfect world model, no sampling "
    "noise), to see where the model's plan and the perfect model's plan part; the energy is the same image "
    "energy either way")
Seed = Annotated[int, Field(ge=0, le=2**31 - 1)]
MAX_WAYPOINTS = 256
MAX_ZONES = 32  # forbidden rectangles, and as many circles, per request or workspace
MAX_ACTIONS = 512
MAX_SAMPLES = 64  # samples per step
MAX_LOOKS = 9  # look_around offsets: each one more rollout of every candidate


def _printable(v: str) -> str:
    if not v.isprintable():
        raise ValueError("must be printable text (no control characters)")
    return v


SessionName = Annotated[str, StringConstraints(min_length=1, max_length=120), AfterValidator(_printable)]
Label = Annotated[str, StringConstraints(max_length=40), AfterValidator(_printable)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Pose(Strict):
    x: Coord
    y: Coord
    yaw: Yaw = 0.0

    def as_list(self) -> list[float]:
        return [self.x, self.y, self.yaw]


class WorldRef(Strict):
    family: Family = "rooms"
    seed: int = Field(0, ge=0, lt=2_000_000, description="map seed; held-out maps are >= 1_000_000")


class PlanningSettings(Strict):
    """How a planner rolls out each candidate: the sampler, the time skip and the feedback."""
    sampler: SamplerKind = DEFAULT_SAMPLER_KIND
    steps: int = Field(DEFAULT_SAMPLER_STEPS, ge=2, le=1000,
                       description="denoising steps (>= 2 here; one, the model's blurry x_0 guess, is for offline "
                                   "evaluation)")
    timestep_spacing: Optional[TimestepSpacing] = Field(
        None, description="which training steps the sampler visits: leading (official) or trailing (from step "
                          "999 down); omit for the model's default (trailing for v-prediction)")
    time_skip: int = Field(1, ge=1, le=16, description="frames composed into one prediction (Eq. 2)")
    feedback: Feedback = "latent"
    seed: Optional[Seed] = Field(None, description="omit for a fresh seed; the response returns it")


class SamplerSettings(PlanningSettings):
    """A rollout's settings: a planner's, and how many predictions a hop makes and how many samples a step."""
    block: int = Field(1, ge=1, le=16, description="predictions made from one window before they are fed back "
                                                    "(1: each is; b: b times fewer hops through imagined frames)")
    samples: int = Field(1, ge=1, le=MAX_SAMPLES, description="samples per step (their spread is shown)")


DatasetName = Annotated[str, StringConstraints(pattern=NAME_PATTERN)]
TRAJ_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}$"
TrajName = Annotated[str, StringConstraints(pattern=TRAJ_PATTERN)]


class DatasetRef(Strict):
    """A start frame of a dataset (configured by name in the server settings; names are ids, never paths)."""
    name: DatasetName
    traj: TrajName
    t: int = Field(3, ge=0, le=1_000_000, description="frame index: the last context frame")
    replay: bool = Field(False, description="the path is the recorded one: the truth is its recorded frames")

    @field_validator("traj")
    @classmethod
    def _no_dots(cls, v: str) -> str:
        if ".." in v:
            raise ValueError("a trajectory name is an id, not a path")
        return v


# --- a rollout's source: where its context frames (and its truth) come from -----------------------------
class WorldSource(WorldRef):
    """A pose on a map of the embedded world: the oracle renders the context and the truth."""
    kind: Literal["world"] = "world"

    def to_json(self) -> dict:
        return {"world": {"family": self.family, "seed": self.seed}}


class DatasetSource(DatasetRef):
    """A recorded frame of a configured dataset: its frames are the context; the truth is its map's render,
    the nearest recorded frame or (``replay``) the recorded frames themselves."""
    kind: Literal["dataset"] = "dataset"

    def to_json(self) -> dict:
        return {"dataset": {"name": self.name, "traj": self.traj, "t": self.t, **({"replay": True} if self.replay else {})}}


class UploadSource(Strict):
    """An uploaded image (an unknown environment): repeated as the context; no truth."""
    kind: Literal["upload"] = "upload"
    upload_id: Id

    def to_json(self) -> dict:
        return {"upload_id": self.upload_id}


Source = Annotated[Union[WorldSource, DatasetSource, UploadSource], Field(discriminator="kind")]


class OneSource:
    """The typed source of a request or document that names exactly one of world, dataset or upload_id."""

    @property
    def source(self) -> WorldSource | DatasetSource | UploadSource:
        if self.world is not None:
            return WorldSource(family=self.world.family, seed=self.world.seed)
        if self.dataset is not None:
            return DatasetSource(**self.dataset.model_dump())
        return UploadSource(upload_id=self.upload_id)


class RolloutRequest(OneSource, Strict):
    """A start (a map pose, a dataset frame, or an uploaded image) and a path: waypoints to resample, or
    per-step actions. With a dataset the start pose is that frame's recorded pose (``start`` is ignored)."""
    world: Optional[WorldRef] = None
    upload_id: Optional[Id] = None
    dataset: Optional[DatasetRef] = None
    start: Pose = Pose(x=0.0, y=0.0, yaw=0.0)
    waypoints: Optional[list[tuple[Coord, Coord]]] = Field(None, max_length=MAX_WAYPOINTS)
    actions: Optional[list[tuple[StepLen, StepLen, StepYaw]]] = Field(
        None, max_length=MAX_ACTIONS, description="metric per-step relative poses (dx fwd, dy left [m], dyaw [rad])")
    speed: Speed = 1.0
    settings: SamplerSettings = SamplerSettings()
    wait: bool = Field(False, description="block until done (up to wait_s) and return the result")
    wait_s: float = Field(60.0, ge=0.0, le=600.0, allow_inf_nan=False)

    @model_validator(mode="after")
    def _one_of(self):
        if sum(x is not None for x in (self.world, self.upload_id, self.dataset)) != 1:
            raise ValueError("give exactly one of 'world' (a map), 'dataset' (a dataset start frame) or "
                             "'upload_id' (an uploaded image)")
        if (self.waypoints is None) == (self.actions is None):
            raise ValueError("give exactly one of 'waypoints' (a drawn path) or 'actions' (per-step motions)")
        if self.waypoints is not None and len(self.waypoints) == 0:
            raise ValueError("'waypoints' is empty: click at least one point on the ground")
        if self.actions is not None and len(self.actions) == 0:
            raise ValueError("'actions' is empty: give at least one step")
        return self


class TruthRequest(Strict):
    world: WorldRef
    poses: list[tuple[Coord, Coord, Yaw]] = Field(..., min_length=1, max_length=MAX_ACTIONS)
    size: int = Field(64, ge=16, le=256)


class PathRequest(Strict):
    start: Pose
    waypoints: list[tuple[Coord, Coord]] = Field(..., min_length=1, max_length=MAX_WAYPOINTS)
    speed: Speed = 1.0
    time_skip: int = Field(1, ge=1, le=16)
    block: int = Field(1, ge=1, le=16, description="the path is cut to whole hops of time skip x block frames")


class DriveStart(Strict):
    workspace: Optional[Id] = None
    world: Optional[WorldRef] = None
    upload_id: Optional[Id] = None
    start: Optional[Pose] = None
    settings: SamplerSettings = SamplerSettings()


class DriveStep(Strict):
    workspace: Id
    dx: float = Field(0.25, ge=-2.0, le=2.0, allow_inf_nan=False,
                      description="metres forward; the world moves (dx, dy) at most time_shift x 0.25 m (its speed: "
                                  "the answer's 'capped' says when it cut the step)")
    dy: float = Field(0.0, ge=-2.0, le=2.0, allow_inf_nan=False, description="metres left")
    dyaw_deg: float = Field(0.0, ge=-90.0, le=90.0, allow_inf_nan=False, description="degrees counter-clockwise")
    time_shift: int = Field(1, ge=1, le=16, description="frames ahead (k)")


class WaypointsBody(Strict):
    waypoints: list[tuple[Coord, Coord]] = Field(..., max_length=MAX_WAYPOINTS)


class PointBody(Strict):
    x: Coord
    y: Coord


class WorkspaceUpdate(Strict):
    world: Optional[WorldRef] = None
    start: Optional[Pose] = None
    waypoints: Optional[list[tuple[Coord, Coord]]] = Field(None, max_length=MAX_WAYPOINTS)
    speed: Optional[Speed] = None
    settings: Optional[SamplerSettings] = None
    upload_id: Optional[Id] = None
    use_upload: Optional[bool] = None
    goal: Optional[Pose] = None
    frame: Optional[int] = Field(None, ge=0, le=MAX_ACTIONS)
    preset: Optional[str] = Field(None, pattern=r"^[a-z_]{1,40}$", description=(
        "the constraint preset planning uses (GET /api/planning/presets); an explicit null: none"))


class SelectFrame(Strict):
    frame: int = Field(..., ge=0, le=MAX_ACTIONS)


class RolloutShown(Strict):
    rollout_id: Id


class ExportRequest(Strict):
    rollout_id: Id
    format: Literal["gif", "mp4"] = "gif"
    fps: float = Field(4.0, ge=0.5, le=30.0, allow_inf_nan=False)
    scale: int = Field(4, ge=1, le=8, description="pixel upscaling of the 64x64 frames")
    truth: bool = Field(True, description="put the truth beside the prediction")


class SessionSettings(SamplerSettings):
    seed: Seed  # a saved session always has its seed


class SessionDoc(OneSource, Strict):
    """A saved session: everything a replay needs (start, actions, seed, settings)."""
    version: Literal[1, 2] = 2  # 2 records the timestep spacing; 1 predates it (every sampler was leading then)
    name: SessionName = "session"
    model: ModelName
    world: Optional[WorldRef] = None
    upload_id: Optional[Id] = None
    dataset: Optional[DatasetRef] = None
    start: Pose
    actions: list[tuple[StepLen, StepLen, StepYaw]] = Field(..., min_length=1, max_length=MAX_ACTIONS)
    waypoints: Optional[list[tuple[Coord, Coord]]] = Field(None, max_length=MAX_WAYPOINTS)
    speed: Speed = 1.0
    settings: SessionSettings
    goal: Optional[Pose] = Field(None, description="the planning goal of the workspace it was saved from")
    forbidden: list[Rect] = Field(default_factory=list, max_length=MAX_ZONES, description="its forbidden rectangles")
    circles: list[Circle] = Field(default_factory=list, max_length=MAX_ZONES, description="its forbidden circles")
    frame: int = Field(0, ge=0, le=MAX_ACTIONS)
    created: float = Field(0.0, ge=0, le=1e11, allow_inf_nan=False)
    frames_sha256: Optional[Annotated[str, StringConstraints(pattern=r"^[0-9a-f]{64}$")]] = None

    @model_validator(mode="after")
    def _one_source(self):
        if sum(x is not None for x in (self.world, self.upload_id, self.dataset)) != 1:
            raise ValueError("a session has exactly one of 'world', 'dataset' or 'upload_id'")
        return self

    @model_validator(mode="after")
    def _version_1_sampled_leading(self):
        if self.version == 1 and self.settings.timestep_spacing is None:
            self.settings.timestep_spacing = "leading"  # so that it replays the frames it saved
        return self


class SaveSession(Strict):
    rollout_id: Id
    name: SessionName = "session"
    frame: int = Field(0, ge=0, le=MAX_ACTIONS)


class SelectModel(Strict):
    name: ModelName


class AuthBody(Strict):
    token: str = Field(..., min_length=1, max_length=256)


# --- planning (items 5-7) ---------------------------------------------------------------------------
class Rect(Strict):
    xmin: Coord
    ymin: Coord
    xmax: Coord
    ymax: Coord

    @model_validator(mode="after")
    def _ordered(self):
        if self.xmax <= self.xmin or self.ymax <= self.ymin:
            raise ValueError("a forbidden zone needs xmax > xmin and ymax > ymin")
        return self


class Circle(Strict):
    x: Coord
    y: Coord
    radius: float = Field(..., gt=0.0, le=100.0, allow_inf_nan=False, description="metres")


class CandidateRef(Strict):
    """One candidate of a workspace's ranking or plan: what the page selects, and offers as a new path."""
    plan_id: str = Field(..., pattern=PLAN_ID_PATTERN, description="the ranking's or the plan's id")
    index: int = Field(..., ge=-1, le=255, description="the candidate's index (-1: the CEM plan itself)")


class WorkspacePlan(Strict):
    """Rank or plan toward a workspace's goal (what the page and the scene send)."""
    n: int = Field(32, ge=2, le=64, description="samples ranked, or the CEM population (32: as Table 2 measured)")
    horizon: int = Field(8, ge=1, le=32)
    preset: Optional[str] = Field(None, pattern=r"^[a-z_]{1,40}$")
    world_model: PlanningWorldModel = Field("model", description=PLANNING_WORLD_MODEL_HELP)
    time_skip: Optional[int] = Field(None, ge=1, le=16, description=(
        "frames composed into one prediction while planning; omit for 8 where it divides the horizon (the planning "
        "time skip of docs/planning.md), else the workspace's"))


class RankRequest(Strict):
    world: WorldRef
    start: Pose
    goal: Pose
    n: int = Field(16, ge=1, le=128, description="policy samples")
    horizon: int = Field(8, ge=1, le=32)
    settings: PlanningSettings = PlanningSettings()
    forbidden: list[Rect] = Field(default_factory=list, max_length=MAX_ZONES)
    forbidden_circles: list[Circle] = Field(default_factory=list, max_length=MAX_ZONES)
    preset: Optional[Annotated[str, StringConstraints(pattern=r"^[a-z_]{1,40}$")]] = None
    world_model: PlanningWorldModel = Field("model", description=PLANNING_WORLD_MODEL_HELP)
    # Straight ahead by default: on the validation world looking around moved the learned model's plans within error
    # and the oracle's by far more (docs/planning-validation.md, Looking around)
    look_around: list[LookYaw] = Field(default_factory=lambda: [0.0], max_length=MAX_LOOKS,
                                       description="yaw offsets (rad), 0 among them: each candidate's final position "
                                                   "is imagined once per offset and its best view scores it")
    wait: bool = False
    wait_s: float = Field(120.0, ge=0.0, le=600.0, allow_inf_nan=False)

    @field_validator("look_around")
    @classmethod
    def _straight_first(cls, offsets: list[float]) -> list[float]:
        looks = list(look_around_offsets(offsets))  # 0 first, each once: what the energy looks by
        if len(looks) > MAX_LOOKS:
            raise ValueError(f"at most {MAX_LOOKS} look_around offsets, the straight view (0) included; got {looks}")
        return looks

    @model_validator(mode="after")
    def _whole_hops(self):
        if self.horizon % self.settings.time_skip:
            raise ValueError(f"the horizon ({self.horizon} steps) must be a multiple of the time skip "
                             f"({self.settings.time_skip}): each prediction composes that many steps")
        return self


NavigationPlanner = Literal["nomad", "nwm_rank", "nwm_cem", "oracle_wm_rank", "pose_oracle_rank"]


class NavigateRequest(Strict):
    """Navigate closed loop from the workspace's start to its goal (nwm.planning.navigate)."""
    planner: NavigationPlanner = Field("nwm_rank", description=(
        "nomad: NoMaD alone (its first sample, as deployed); nwm_rank: NoMaD's samples ranked by the world model; "
        "nwm_cem: CEM in NoMaD's latent space; oracle_wm_rank / pose_oracle_rank: ranked by the true views / the "
        "true distance to the subgoal (ceilings)"))
    n: int = Field(16, ge=2, le=64, description="NoMaD samples ranked (or CEM's population) per plan")
    route_spacing: float = Field(1.0, ge=0.25, le=4.0, allow_inf_nan=False,
                                 description="metres between the route's goal images")
    execute: int = Field(2, ge=1, le=8, description="steps of each plan executed before planning again")


class PlanRequest(RankRequest):
    n: int = Field(32, ge=2, le=240, description="CEM population")
    topk: int = Field(5, ge=1, le=64)
    iterations: int = Field(2, ge=1, le=10)
    repeats: int = Field(1, ge=1, le=8)
    # The defaults: on the validation world CEM in the policy's latent space reached ATE 2.35, per step from the
    # policy's samples 2.72 (paired -0.37 +- 0.13), the official straight-line fan 5.51 (docs/planning.md)
    parameterisation: Literal[PARAMETERISATIONS] = Field(
        "policy_noise", description="policy_noise: the policy's diffusion noises (every candidate a policy sample); "
                                    "per_step: a (dx, dy, dyaw) per step; official: one straight segment and a turn")
    first: Literal[FIRST_POPULATIONS] = Field(
        "policy", description="the first population: the policy's samples (not official) or Gaussian draws")

    @model_validator(mode="after")
    def _policy_first_not_official(self):
        if self.first == "policy" and self.parameterisation == "official":
            raise ValueError("a first population of policy samples needs parameterisation 'per_step' or "
                             "'policy_noise'")
        return self


# --- datasets (item 1), A/B (docs/explorer.md, Also expected) --------------------------------------------
class DatasetReplay(Strict):
    """Replay the recorded motion of a trajectory from frame ``t`` through the model, beside its real frames."""
    t: int = Field(3, ge=0, le=1_000_000, description="the last context frame")
    steps: int = Field(8, ge=1, le=MAX_ACTIONS, description="predictions")
    settings: SamplerSettings = SamplerSettings()
    model: Optional[ModelName] = None
    wait: bool = False
    wait_s: float = Field(60.0, ge=0.0, le=600.0, allow_inf_nan=False)


class WorkspaceReplay(Strict):
    steps: int = Field(8, ge=1, le=MAX_ACTIONS)


class ABArm(Strict):
    """One side of an A/B comparison: a model (default: the hosted one) and sampler settings."""
    model: Optional[ModelName] = None
    settings: SamplerSettings = SamplerSettings()
    label: Label = ""


class ABRequest(OneSource, Strict):
    """Two checkpoints or two sampler settings on one trajectory: side-by-side strips and error curves."""
    world: Optional[WorldRef] = None
    dataset: Optional[DatasetRef] = None
    upload_id: Optional[Id] = None
    start: Pose = Pose(x=0.0, y=0.0, yaw=0.0)
    waypoints: Optional[list[tuple[Coord, Coord]]] = Field(None, max_length=MAX_WAYPOINTS)
    actions: Optional[list[tuple[StepLen, StepLen, StepYaw]]] = Field(None, max_length=MAX_ACTIONS)
    replay_steps: Optional[int] = Field(None, ge=1, le=MAX_ACTIONS,
                                        description="with 'dataset': replay this many recorded steps")
    speed: Speed = 1.0
    a: ABArm = ABArm()
    b: ABArm = ABArm()
    wait: bool = False
    wait_s: float = Field(120.0, ge=0.0, le=600.0, allow_inf_nan=False)

    @model_validator(mode="after")
    def _one_of(self):
        if sum(x is not None for x in (self.world, self.upload_id, self.dataset)) != 1:
            raise ValueError("give exactly one of 'world', 'dataset' or 'upload_id'")
        given = sum(x is not None for x in (self.waypoints, self.actions, self.replay_steps))
        if given != 1:
            raise ValueError("give exactly one of 'waypoints', 'actions' or 'replay_steps' (with a dataset)")
        if self.replay_steps is not None and self.dataset is None:
            raise ValueError("'replay_steps' replays a dataset trajectory: give 'dataset' too")
        if (self.waypoints is not None and not self.waypoints) or (self.actions is not None and not self.actions):
            raise ValueError("the path is empty")
        return self


class WorkspaceAB(Strict):
    a: ABArm = ABArm()
    b: ABArm = ABArm()


# --- responses --------------------------------------------------------------------------------------------
Finite = Annotated[float, Field(allow_inf_nan=False)]


class PathPreview(Strict):
    """A workspace's drawn path resampled into per-step actions: what its rollout will use, and its cost."""
    steps: list[tuple[Finite, Finite, Finite]] = Field(default_factory=list, max_length=MAX_ACTIONS * 16,
                                                       description="metric per-step relative poses")
    poses: list[tuple[Finite, Finite, Finite]] = Field(default_factory=list, max_length=MAX_ACTIONS * 16)
    actions: list[tuple[Finite, Finite, Finite]] = Field(default_factory=list, max_length=MAX_ACTIONS * 16,
                                                         description="the official normalised actions")
    violations: list[int] = Field(default_factory=list, max_length=MAX_ACTIONS * 16,
                                  description="steps that enter a forbidden zone")
    walls: list[int] = Field(default_factory=list, max_length=MAX_ACTIONS * 16,
                             description="frames at which the robot, driven along the path, was stopped by a wall "
                                         "(or slid along it; server.paths.wall_frames): their truth stands where it "
                                         "really is, the model imagines the drawn pose")
    cost_s: Finite = Field(0.0, ge=0, description="estimated seconds")
    predictions: int = Field(0, ge=0)

    @computed_field(description="the bumps into walls in words, as the page and the scene say them")
    @property
    def wall_warning(self) -> str:
        return wall_warning(len(self.walls), len(self.poses))
