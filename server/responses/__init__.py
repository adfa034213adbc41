"""Response schemas: what each route answers (its ``response_model``), bounded like the requests, one module
per concern. Payloads that another module owns the shape of (a model card, a map) are open mappings beside the
fields the page reads. Routers use them as ``from server import responses as R``."""
from server.responses.base import LIST, JobTiming, Open, Out, Triple
from server.responses.datasets import (DatasetInfo, DatasetList, DatasetUnavailable, MapRef, TrajectoryDetail,
                                       TrajectoryPage, TrajectoryRow)
from server.responses.planning import (CEMIteration, Candidate, NavigationOut, NavigationPlan, PlanPath,
                                       PlanningAsked, PlanningOut, PlanningPolicy, Presets)
from server.responses.rollouts import (MAX_FRAMES, ABArmOut, ABCurves, ABOut, ABSummary, DriveStarted, DriveStepped,
                                       Exported, FrameRef, Meter, Rollout, RolloutImages, RolloutMetrics,
                                       RolloutTiming, RolloutTruth, StepAction, Upload)
from server.responses.service import (AuthState, Cancelled, CardBaseline, CardDifference, CardFigure, CardInterval,
                                      CardLimit, CardRecord, CardStep, DatasetFrame, Deleted, DriveAt, FrameAt,
                                      Frames, Health, JobState, Limit, ModelCard, ModelList, ModelRow, Options,
                                      Phase, QueueState, Ready, Resampled, SamplerDefaults, SessionImported,
                                      SessionList, SessionRow, SessionSaved, SessionValid, Shown, WorkspaceState,
                                      WorldMapOut, Worlds)

__all__ = [
    "LIST", "JobTiming", "Open", "Out", "Triple",
    "DatasetInfo", "DatasetList", "DatasetUnavailable", "MapRef", "TrajectoryDetail", "TrajectoryPage",
    "TrajectoryRow",
    "CEMIteration", "Candidate", "NavigationOut", "NavigationPlan", "PlanPath", "PlanningAsked", "PlanningOut",
    "PlanningPolicy", "Presets",
    "MAX_FRAMES", "ABArmOut", "ABCurves", "ABOut", "ABSummary", "DriveStarted", "DriveStepped", "Exported", "FrameRef",
    "Meter", "Rollout", "RolloutImages", "RolloutMetrics", "RolloutTiming", "RolloutTruth", "StepAction", "Upload",
    "AuthState", "Cancelled", "CardBaseline", "CardDifference", "CardFigure", "CardInterval", "CardLimit",
    "CardRecord", "CardStep", "DatasetFrame", "Deleted", "DriveAt", "FrameAt", "Frames", "Health", "JobState",
    "Limit", "ModelCard", "ModelList", "ModelRow", "Options", "Phase", "QueueState", "Ready", "Resampled",
    "SamplerDefaults", "SessionImported", "SessionList", "SessionRow", "SessionSaved", "SessionValid", "Shown",
    "WorkspaceState", "WorldMapOut", "Worlds",
]
