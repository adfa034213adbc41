"""What only the embedded world can give an evaluation: the truth's view at any pose (its map and renderer).

- **Coarse retrieval** (the original protocol): the truth among 8 fixed distractors, a ring at +-0.5 m /
  +-20 deg, the context pose and the pose another example's action reaches; index 0 wins ties. Chance 1/9.
- **Hard retrieval**: the truth among a fine ring (+-0.25 m forward and sideways, +-10 deg yaw) and random
  poses 0.25-1 m away facing within 30 deg of the truth, every candidate reachable from the truth (free, and the
  straight segment to it crosses no wall face): views of the same room. Ties are broken at random (seeded);
  chance is 1 / the number of candidates of each set (a ring pose in a wall is left out).
- **Blur null**: the mean of 12 renders jittered around the true pose (sigma 0.25 m, 10 deg; reachable jitters
  only): it knows the answer and only hedges, so it exposes metrics that reward blur.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from nwm.data import actions as A
from nwm.data.transforms import images_to_tensor
from nwm.metrics.image import ssim
from nwm.worlds.dataset import DatasetTruth
from nwm.worlds.explore import ROBOT_RADIUS

COARSE_OFFSETS = (  # metric offsets (dx, dy, dyaw) applied in the target's frame
    (0.5, 0.0, 0.0), (-0.5, 0.0, 0.0), (0.0, 0.5, 0.0), (0.0, -0.5, 0.0),
    (0.0, 0.0, math.radians(20)), (0.0, 0.0, -math.radians(20)),
)
COARSE_CANDIDATES = len(COARSE_OFFSETS) + 3  # with the truth, the context pose and another example's reach
FINE_RING = (
    (0.25, 0.0, 0.0), (-0.25, 0.0, 0.0), (0.0, 0.25, 0.0), (0.0, -0.25, 0.0),
    (0.0, 0.0, math.radians(10)), (0.0, 0.0, -math.radians(10)),
)
HARD_CANDIDATES = 12          # the truth, the ring, and random nearby poses to fill up (where free space allows)
HARD_DISTANCE = (0.25, 1.0)   # m from the truth, random candidates
HARD_YAW = math.radians(30)   # random candidates face within this of the truth: they see the same room
BLUR_VIEWS, BLUR_SIGMA = 12, (0.25, 0.25, math.radians(10))
_PATH_STEP = 0.05             # m between the points of a segment checked for free space


def reachable(world_map, origin, poses, clearance: float = ROBOT_RADIUS) -> np.ndarray:
    """(M,) bool: each pose (M, 3) is free with ``clearance`` and the straight segment from ``origin`` (3,) to it
    crosses no wall face of the map and passes through no solid or pillar."""
    poses = np.asarray(poses, np.float64).reshape(-1, 3)
    a, b = np.asarray(origin, np.float64)[:2], poses[:, :2]
    ok = world_map.is_free(b, clearance)
    if len(world_map.segments):
        p, q = world_map.segments[:, :2], world_map.segments[:, 2:]
        cross = lambda o, u, v: (u[..., 0] - o[..., 0]) * (v[..., 1] - o[..., 1]) - \
            (u[..., 1] - o[..., 1]) * (v[..., 0] - o[..., 0])
        a_, b_ = a[None, None], b[:, None]                      # (1, 1, 2), (M, 1, 2) against (S, 2)
        d1, d2 = cross(p, q, a_), cross(p, q, b_)
        d3, d4 = cross(a_, b_, p), cross(a_, b_, q)
        ok &= ~((d1 * d2 < 0) & (d3 * d4 < 0)).any(-1)
    steps = max(2, int(np.ceil(np.linalg.norm(b - a, axis=-1).max(initial=0.0) / _PATH_STEP)) + 1)
    along = a + np.linspace(0, 1, steps)[None, :, None] * (b - a)[:, None]   # (M, steps, 2)
    return ok & world_map.is_free(along, 0.0).all(-1)


def nearest(similarities: torch.Tensor, rng: np.random.Generator | None = None) -> int:
    """Index of the largest similarity; ties go to a random one of them (``rng``), or to the first without."""
    s = similarities.double().cpu().numpy()
    best = np.flatnonzero(s == s.max())
    return int(best[0] if rng is None else rng.choice(best))


class Oracle(DatasetTruth):
    """The truth of a world dataset (:class:`~nwm.worlds.dataset.DatasetTruth`) at the model's image size, and
    the retrieval candidates and nulls drawn from it."""

    def __init__(self, dataset_dir, image_size: int):
        super().__init__(dataset_dir)
        self.image_size = image_size

    def views(self, traj_name, poses) -> torch.Tensor:
        """(M, 3, S, S) renders in [-1, 1] of world poses (M, 3) in the trajectory's map."""
        return images_to_tensor(self.render(traj_name, poses, self.image_size))

    @staticmethod
    def coarse_candidates(target_pose, context_pose, other_target_pose) -> np.ndarray:
        """(COARSE_CANDIDATES, 3) world poses; index 0 is the truth."""
        offsets = np.asarray(COARSE_OFFSETS)
        shifted = A.compose(np.repeat(target_pose[None], len(offsets), 0), offsets)
        return np.concatenate([target_pose[None], shifted, context_pose[None], other_target_pose[None]])

    def hard_candidates(self, traj_name, target_pose, rng: np.random.Generator) -> np.ndarray:
        """(M, 3) world poses, M <= HARD_CANDIDATES; index 0 is the truth, every other one reachable from it."""
        world_map, target = self.world_map(traj_name), np.asarray(target_pose, np.float64)
        ring = A.compose(np.repeat(target[None], len(FINE_RING), 0), np.asarray(FINE_RING))
        found = [target[None], ring[reachable(world_map, target, ring)]]
        for _ in range(20):  # random nearby poses until the set is full (a cramped corner may not fill it)
            missing = HARD_CANDIDATES - sum(len(f) for f in found)
            if missing <= 0:
                break
            n = 4 * missing
            distance, bearing = rng.uniform(*HARD_DISTANCE, n), rng.uniform(-np.pi, np.pi, n)
            offsets = np.stack([distance * np.cos(bearing), distance * np.sin(bearing),
                                rng.uniform(-HARD_YAW, HARD_YAW, n)], 1)
            poses = A.compose(np.repeat(target[None], n, 0), offsets)
            found.append(poses[reachable(world_map, target, poses)][:missing])
        return np.concatenate(found)

    def blur_null(self, traj_name, target_pose, rng: np.random.Generator) -> torch.Tensor:
        """(3, S, S): the mean of BLUR_VIEWS renders at reachable poses jittered around the truth."""
        world_map, target = self.world_map(traj_name), np.asarray(target_pose, np.float64)
        jitter = rng.normal(0.0, BLUR_SIGMA, size=(8 * BLUR_VIEWS, 3))
        poses = A.compose(np.repeat(target[None], len(jitter), 0), jitter)
        poses = poses[reachable(world_map, target, poses)][:BLUR_VIEWS]
        return self.views(traj_name, poses if len(poses) else target[None]).mean(0)

    def hits(self, images: torch.Tensor, views: torch.Tensor, rng: np.random.Generator | None = None) -> bool:
        """Whether ``images`` (1, 3, S, S) is nearest (SSIM) to views[0], the truth, among ``views``."""
        return nearest(ssim(images.expand_as(views), views), rng) == 0
