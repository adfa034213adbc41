"""What a rollout answers (``server.engine.RolloutResult.to_response``), its meter, A/B comparisons of two
rollouts, uploads, live drive and export."""
from __future__ import annotations

from typing import Annotated, Any, Literal, Optional

from pydantic import Field, StringConstraints

from server.responses.base import LIST, JobTiming, Out, Triple
from server.schemas import MAX_SAMPLES, Finite, Id, SamplerSettings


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


class ABArmOut(Out):
    """One side of an A/B comparison: what it ran (its label), the model, and its rollout."""
    label: str = Field(..., max_length=256)
    model: str = Field(..., max_length=128)
    rollout_id: str = Field(..., max_length=64)
    rollout: Rollout


class ABCurves(Out):
    """Per frame: each arm's PSNR and SSIM to the truth (empty without one), and A against B."""
    psnr_a: list[Finite] = Field(..., max_length=MAX_FRAMES)
    psnr_b: list[Finite] = Field(..., max_length=MAX_FRAMES)
    ssim_a: list[Finite] = Field(..., max_length=MAX_FRAMES)
    ssim_b: list[Finite] = Field(..., max_length=MAX_FRAMES)
    psnr_a_vs_b: list[Finite] = Field(..., max_length=MAX_FRAMES)
    ssim_a_vs_b: list[Finite] = Field(..., max_length=MAX_FRAMES)


class ABSummary(Out):
    """The curves' means (null where a curve is empty), and which arm is nearer the truth where there is one."""
    mean_psnr_a: Optional[Finite]
    mean_psnr_b: Optional[Finite]
    mean_ssim_a: Optional[Finite]
    mean_ssim_b: Optional[Finite]
    mean_psnr_a_vs_b: Optional[Finite]
    closer_to_truth: Optional[Literal["a", "b"]] = Field(None, description="left out without a truth")


class ABOut(Out):
    """An A/B comparison (``server.explorer.ab``): both rollouts, error curves, a summary, and what the truth is."""
    id: str = Field(..., max_length=64)
    a: ABArmOut
    b: ABArmOut
    curves: ABCurves
    truth: RolloutTruth
    summary: ABSummary
    timing: Optional[JobTiming] = None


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
