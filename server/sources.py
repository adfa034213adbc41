"""What a rollout's source gives the model worker: its context frames, the truth to compare the predictions with,
and the map the robot moves in (``world_map``; None where there is none). ``frames_of`` is the one place that tells
the three kinds of source apart."""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Optional

import numpy as np

from nwm.data import transforms as T
from server.cache import BoundedCache
from server.datasets import DatasetHost
from server.errors import ExplorerError
from server.schemas import DatasetSource, Source, UploadSource, WorldSource

OOD_WARNING = ("Unknown environment: this image is out of the training distribution (the model was trained "
               "on the embedded world), so expect the imagined frames to drift. The context is this image "
               "repeated 4 times; there is no ground truth.")
NO_TRUTH = {"kind": "none"}


@lru_cache(maxsize=32)
def get_map(family: str, seed: int):
    from nwm.worlds import make_map
    try:
        return make_map(family, int(seed))
    except ValueError as e:
        raise ExplorerError(404, str(e)) from None


def truth_render_settings() -> dict:
    """How the server draws the truth: anti-aliased as the embedded datasets are. Its frames and the
    planners' oracle world model share these, so an oracle plan sees the views the page shows as truth."""
    from nwm.worlds import DATASET_SUPERSAMPLE
    return {"supersample": DATASET_SUPERSAMPLE}


def render_truth(family: str, seed: int, poses, size: int = 64) -> np.ndarray:
    """The oracle's frames (the model's context, goals, truth)."""
    from nwm.worlds import render
    return render(get_map(family, seed), np.asarray(poses, np.float64).reshape(-1, 3), size=size,
                  **truth_render_settings())


@dataclass
class WorldFrames:
    source: WorldSource
    warning: Optional[str] = None

    @property
    def world_map(self):
        return get_map(self.source.family, self.source.seed)

    def context(self, start, context_size: int, size: int, spacing: float) -> np.ndarray:
        from nwm.worlds import approach_poses
        back = approach_poses(self.world_map, start, context_size, spacing)
        return render_truth(self.source.family, self.source.seed, back, size)

    def truth(self, poses, size: int, time_skip: int = 1) -> tuple[Optional[np.ndarray], dict]:
        return render_truth(self.source.family, self.source.seed, poses, size), {"kind": "oracle"}


@dataclass
class DatasetFrames:
    source: DatasetSource
    datasets: DatasetHost
    warning: Optional[str] = None
    world_map = None   # no map to move in: its truth is a recorded frame

    def context(self, start, context_size: int, size: int, spacing: float) -> np.ndarray:
        return self.datasets.context(self.source, context_size, size)

    def truth(self, poses, size: int, time_skip: int = 1) -> tuple[Optional[np.ndarray], dict]:
        """A replay's truth is the recorded frame of each prediction (``time_skip`` frames apart)."""
        replay = self.source.t + time_skip * np.arange(1, len(poses) + 1) if self.source.replay else None
        return self.datasets.truth(self.source, poses, size, replay)


@dataclass
class UploadFrames:
    image: np.ndarray
    warning: Optional[str] = OOD_WARNING
    world_map = None   # one image: nowhere to move

    def context(self, start, context_size: int, size: int, spacing: float) -> np.ndarray:
        return np.repeat(T.resize(self.image, size)[None], context_size, 0)

    def truth(self, poses, size: int, time_skip: int = 1) -> tuple[Optional[np.ndarray], dict]:
        return None, NO_TRUTH


SourceFrames = WorldFrames | DatasetFrames | UploadFrames


def frames_of(source: Source, datasets: DatasetHost, uploads: BoundedCache[str, np.ndarray]) -> SourceFrames:
    if isinstance(source, WorldSource):
        return WorldFrames(source)
    if isinstance(source, DatasetSource):
        return DatasetFrames(source, datasets)
    if isinstance(source, UploadSource):
        image = uploads.get(source.upload_id)
        if image is None:
            raise ExplorerError(404, f"No uploaded image {source.upload_id!r}: upload it again (uploads are kept "
                                     f"in memory, the {uploads.capacity} most recent).")
        return UploadFrames(image)
    raise TypeError(f"not a rollout source: {source!r}")
