"""A configured dataset, a page of its trajectories, one trajectory (``server.datasets.DatasetHost``)."""
from __future__ import annotations

from typing import Literal, Optional, Union

from pydantic import Field

from server.responses.base import LIST, Out, Triple
from server.schemas import Finite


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
