"""What every response model is built from: closed (``Out``) or open (``Open``) models, and their common bounds."""
from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from server.schemas import Finite

LIST = 100_000  # the largest list a response carries (poses, steps, frames of a long trajectory)
Triple = Annotated[list[Finite], Field(min_length=3, max_length=3)]   # a pose or a step: (x, y, yaw), (dx, dy, dyaw)


class Out(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Open(BaseModel):
    """A payload whose further fields another module owns."""
    model_config = ConfigDict(extra="allow")


class JobTiming(Out):
    """How long a planning or A/B job computed, queue wait excluded."""
    compute_ms: Finite = Field(..., ge=0)
