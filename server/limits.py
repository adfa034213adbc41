"""The values each numeric field of the page and the scene accepts, read from the request schemas' own bounds
(their JSON schema, as the OpenAPI document publishes it) and tightened by the server's caps, so that the
forms check exactly what the API validates. ``GET /api/options`` serves them; the scene reads them here."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from functools import lru_cache

from pydantic import BaseModel

from server.schemas import DatasetRef, SamplerSettings, WorkspacePlan, WorkspaceReplay, WorldRef
from server.settings import Settings


@dataclass(frozen=True)
class Limit:
    label: str
    minimum: float
    maximum: float
    integer: bool

    def capped(self, maximum: float) -> "Limit":
        return Limit(self.label, self.minimum, float(min(self.maximum, maximum)), self.integer)

    def clamp(self, value: float) -> float:
        return min(max(value, self.minimum), self.maximum)

    @property
    def bounds(self) -> tuple:
        """(minimum, maximum) as a scene control takes them (whole numbers for an integer field)."""
        return (int(self.minimum), int(self.maximum)) if self.integer else (self.minimum, self.maximum)

    def to_json(self) -> dict:
        return asdict(self)


@lru_cache(maxsize=None)
def schema_limit(model: type[BaseModel], field: str, label: str) -> Limit:
    """A field's bounds from ``model``'s JSON schema (an optional field's non-null branch; an exclusive
    bound of a whole number is the next one in)."""
    prop = model.model_json_schema()["properties"][field]
    prop = next((p for p in prop.get("anyOf", [prop]) if p.get("type") != "null"), prop)
    integer = prop.get("type") == "integer"
    step = 1 if integer else 0
    lo = prop.get("minimum", prop.get("exclusiveMinimum", -math.inf) + step)
    hi = prop.get("maximum", prop.get("exclusiveMaximum", math.inf) - step)
    return Limit(label, float(lo), float(hi), integer)


def request_limits(settings: Settings) -> dict[str, Limit]:
    """Field -> the values a request may carry on this server (the settings cap samples and predictions)."""
    return {
        "steps": schema_limit(SamplerSettings, "steps", "Steps"),
        "samples": schema_limit(SamplerSettings, "samples", "Samples").capped(settings.max_samples),
        "seed": schema_limit(SamplerSettings, "seed", "Seed"),
        "time_skip": schema_limit(SamplerSettings, "time_skip", "Time skip"),
        "block": schema_limit(SamplerSettings, "block", "Predictions per hop"),
        "map_seed": schema_limit(WorldRef, "seed", "Map seed"),
        "frame_t": schema_limit(DatasetRef, "t", "Frame t"),
        "replay_steps": schema_limit(WorkspaceReplay, "steps", "Replay steps").capped(settings.max_rollout_steps),
        # the page's and the scene's one planning field: samples ranked, or the CEM population
        "planning_n": schema_limit(WorkspacePlan, "n", "Samples (ranked, or the CEM population)"),
    }
