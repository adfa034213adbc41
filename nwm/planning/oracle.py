"""The oracle world model: a perfect world model of the embedded world, behind the planners' interface.

    oracle = OracleWorldModel(wm, world_map, start_pose, render_settings=oracle_render_settings(root))
    rollout = oracle.rollout(context, steps, seed=0, time_skip=1)   # as WorldModel.rollout
    frames = rollout.frames(oracle)                                 # the truth, through the autoencoder

Where :class:`~nwm.world_model.WorldModel` imagines the frame each candidate action reaches, this draws it:
the steps are composed from the start pose exactly as the learned model composes them (Eq. 2 time skip,
``nwm.data.actions``), the world's renderer draws the view at each composed pose with the settings the
dataset was made with, and the real model's autoencoder encodes it, so every energy that compares latents
or decoded frames runs unchanged. No sampler, no noise: the same candidate always gives the same frames.
Planning with it instead of the learned model measures what the learned model costs a planner
(``nwm.planning.navigation_eval``: the oracle rows); the explorer can show it beside the imagination.

:class:`DatasetOracle` binds it to a world dataset (a folder made by ``nwm.worlds.make_dataset``): the map
of each trajectory and the dataset's render settings.
"""
from __future__ import annotations

from collections import OrderedDict

import numpy as np
import torch

from nwm.data import actions as A
from nwm.data.transforms import images_to_tensor
from nwm.world_model import Rollout
from nwm.worlds import DATASET_SUPERSAMPLE, WorldMap, render
from nwm.worlds.dataset import DatasetTruth

CACHE_FRAMES = 8192  # encoded views kept per oracle: a planner's repeats and paired rows revisit poses


class OracleWorldModel:
    """The ground truth of ``world_map`` from ``start_pose`` (x, y, yaw; the last context frame's world pose),
    encoded by ``world_model``'s autoencoder. Offers what planners and energies call on a WorldModel:
    ``rollout``, ``encode``, ``decode``, ``sampler``, ``spacing``, ``context_size``, ``name``."""

    def __init__(self, world_model, world_map: WorldMap, start_pose, *, render_settings: dict | None = None):
        self.world_model = world_model
        self.world_map = world_map
        self.start_pose = np.asarray(start_pose, np.float64).reshape(3)
        self.render_settings = dict(render_settings or {"supersample": DATASET_SUPERSAMPLE})
        self.image_size = world_model.autoencoder.image_size
        self.spacing = world_model.spacing
        self.context_size = world_model.context_size
        self.name = f"oracle of {world_map.name} (encoded by {world_model.name})"
        self._latents: OrderedDict[bytes, torch.Tensor] = OrderedDict()

    def at(self, start_pose) -> "OracleWorldModel":
        """The same world seen from another start pose (a fresh cache: views are keyed by relative pose)."""
        return OracleWorldModel(self.world_model, self.world_map, start_pose, render_settings=self.render_settings)

    def sampler(self, *args, **kwargs):
        """The learned model's sampler, so callers build one as they would; the oracle never samples."""
        return self.world_model.sampler(*args, **kwargs)

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        return self.world_model.encode(images)

    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        return self.world_model.decode(latents)

    def views(self, world_poses) -> torch.Tensor:
        """The renderer's frames (B, 3, H, W) in [-1, 1] at world poses (B, 3)."""
        poses = np.asarray(world_poses, np.float64).reshape(-1, 3)
        return images_to_tensor(render(self.world_map, poses, size=self.image_size, **self.render_settings))

    def world_poses(self, relative_poses) -> np.ndarray:
        """Poses relative to the start (..., 3) -> world poses (..., 3)."""
        rel = np.asarray(relative_poses, np.float64)
        return A.compose(np.broadcast_to(self.start_pose, rel.shape), rel)

    @torch.no_grad()
    def rollout(self, context: torch.Tensor, steps: torch.Tensor, sampler=None, *, seed: int = 0,
                time_skip: int = 1, on_step=None, **model_options) -> Rollout:
        """As :meth:`WorldModel.rollout`: metric per-frame steps (N, T, 3) -> a Rollout of the T / time_skip
        composed poses, with the encoded true view at each. ``context`` and ``sampler`` are accepted and
        not needed (the truth does not depend on past frames); ``model_options`` (feedback, block,
        context_noise) shape only how a learned model imagines, so the truth ignores them."""
        steps = steps.float()
        if time_skip > 1:
            steps = A.step_actions_to_time_skip(steps, time_skip)
        poses = A.integrate(torch.zeros_like(steps[:, 0]), steps)  # (N, T', 3) relative to the start
        latents = self._encoded_views(poses.double().cpu().numpy())
        if on_step is not None:
            for i in range(poses.shape[1]):
                on_step(i, latents[:, i])
        return Rollout(latents, poses, seed)

    def _encoded_views(self, relative_poses: np.ndarray) -> torch.Tensor:
        """Latents (N, T, C, h, w) of the views at relative poses (N, T, 3); each distinct pose is rendered
        and encoded once (repeats of a candidate, and rows that share candidates, hit the cache)."""
        flat = relative_poses.reshape(-1, 3)
        keys = [row.tobytes() for row in flat]
        fresh = {}  # key -> the first row with that pose, for each pose not seen yet
        for i, key in enumerate(keys):
            if key not in self._latents:
                fresh.setdefault(key, i)
        if fresh:
            views = self.views(self.world_poses(flat[list(fresh.values())]))
            self._latents.update(zip(fresh, self.encode(views)))
        latents = torch.stack([self._latents[k] for k in keys])
        for k in keys:
            self._latents.move_to_end(k)
        while len(self._latents) > CACHE_FRAMES:
            self._latents.popitem(last=False)
        return latents.unflatten(0, relative_poses.shape[:2])


class DatasetOracle(DatasetTruth):
    """Oracle world models for the examples of a world dataset (``nwm.worlds.make_dataset``): its truth
    (:class:`~nwm.worlds.dataset.DatasetTruth`: each trajectory's map, the dataset's render settings)."""

    def __init__(self, dataset_dir, world_model):
        super().__init__(dataset_dir)
        self.world_model = world_model

    @classmethod
    def unavailable_reason(cls, dataset_dir) -> str | None:
        """None where the dataset's maps are known, else why no oracle can draw its views."""
        if not cls.available(dataset_dir):
            return (f"{dataset_dir} is not an embedded-world dataset (no trajectories.json naming each "
                    "trajectory's map), so no oracle can render its views")
        return None

    def at(self, traj_name: str, start_pose) -> OracleWorldModel:
        """The oracle of ``traj_name``'s map from the world pose ``start_pose``."""
        return OracleWorldModel(self.world_model, self.world_map(traj_name), start_pose,
                                render_settings=self.render_settings)
