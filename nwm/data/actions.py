"""Pose <-> action conversions: the one owner of the NWM action convention.

Conventions (docs/design.md: Actions, Training windows):
- A pose is (x, y, yaw) in the world frame, yaw counter-clockwise from +x, in radians.
- The action towards a target pose is that pose relative to the last context pose, in its frame
  (dx forward, dy left), dx and dy divided by the dataset's ``metric_waypoint_spacing``, then min-max
  normalised with min (-2.5, -4) and max (5, 4), with no clipping. dyaw is the wrapped yaw difference
  in [-pi, pi), not normalised.
- Eq. 2 of the paper (time skip) composes per-step actions; with relative poses that is pose
  composition, not a plain sum, so that paths which turn stay exact.

Everything works on numpy arrays or torch tensors of shape (..., 3) / (..., 2) / (...).
"""
from __future__ import annotations

import math

import numpy as np
import torch

ACTION_MIN = (-2.5, -4.0)  # official action_stats (waypoint-spacing units)
ACTION_MAX = (5.0, 4.0)


def _lib(a):
    return torch if isinstance(a, torch.Tensor) else np


def _cat(parts):
    return torch.cat(parts, -1) if isinstance(parts[0], torch.Tensor) else np.concatenate(parts, -1)


def _const(like, values):
    if isinstance(like, torch.Tensor):
        return torch.as_tensor(values, dtype=like.dtype, device=like.device)
    return np.asarray(values, dtype=np.result_type(like, np.float32))


def wrap_angle(angle):
    """Wrap radians to [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def to_local(positions, origin_xy, origin_yaw):
    """World positions (..., 2) in the frame of a pose: x forward, y left (NoMaD's to_local_coords)."""
    lib = _lib(positions)
    d = positions - origin_xy
    c, s = lib.cos(origin_yaw), lib.sin(origin_yaw)
    return lib.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


def relative_pose(origin, target):
    """Pose of ``target`` in the frame of ``origin``: (..., 3) metric (dx, dy, dyaw), dyaw wrapped."""
    local = to_local(target[..., :2], origin[..., :2], origin[..., 2])
    return _cat([local, wrap_angle(target[..., 2:3] - origin[..., 2:3])])


def compose(origin, delta):
    """Apply a metric relative pose ``delta`` (..., 3) to ``origin`` (..., 3); yaw wrapped."""
    lib = _lib(delta)
    yaw = origin[..., 2]
    c, s = lib.cos(yaw), lib.sin(yaw)
    x = origin[..., 0] + c * delta[..., 0] - s * delta[..., 1]
    y = origin[..., 1] + s * delta[..., 0] + c * delta[..., 1]
    return lib.stack([x, y, wrap_angle(yaw + delta[..., 2])], -1)


def normalize_xy(xy_spacing):
    """Spacing units -> official normalised units: 2 (a - min) / (max - min) - 1, no clipping."""
    lo, hi = _const(xy_spacing, ACTION_MIN), _const(xy_spacing, ACTION_MAX)
    return 2 * (xy_spacing - lo) / (hi - lo) - 1


def unnormalize_xy(xy_normalised):
    lo, hi = _const(xy_normalised, ACTION_MIN), _const(xy_normalised, ACTION_MAX)
    return (xy_normalised + 1) / 2 * (hi - lo) + lo


def to_spacing_units(delta, spacing: float):
    """Metric relative pose (..., 3) -> (dx, dy) in waypoint-spacing units, yaw unchanged (not normalised)."""
    return _cat([delta[..., :2] / spacing, delta[..., 2:3]])


def metric_to_action(delta, spacing: float):
    """Metric relative pose (..., 3) -> model action (..., 3): normalised (dx, dy), raw wrapped dyaw."""
    return _cat([normalize_xy(delta[..., :2] / spacing), wrap_angle(delta[..., 2:3])])


def action_to_metric(action, spacing: float):
    """Model action (..., 3) -> metric relative pose (..., 3)."""
    return _cat([unnormalize_xy(action[..., :2]) * spacing, action[..., 2:3]])


def poses_to_action(origin, target, spacing: float):
    """The official action for reaching ``target`` from the pose ``origin``."""
    return metric_to_action(relative_pose(origin, target), spacing)


def integrate(origin, steps):
    """Chain metric per-step relative poses (..., T, 3) from ``origin`` (..., 3): poses (..., T, 3)."""
    lib = _lib(steps)
    poses, pose = [], origin
    for i in range(steps.shape[-2]):
        pose = compose(pose, steps[..., i, :])
        poses.append(pose)
    return lib.stack(poses, -2)


def compose_steps(steps):
    """Eq. 2 time skip: the single metric relative pose equal to applying ``steps`` (..., T, 3) in turn."""
    zero = steps[..., 0, :] * 0
    return integrate(zero, steps)[..., -1, :]


def step_actions_to_time_skip(steps, skip: int):
    """Group metric per-step relative poses (..., T, 3) into T/skip composed steps (..., T/skip, 3)."""
    t = steps.shape[-2]
    if t % skip:
        raise ValueError(f"time skip {skip} must divide the number of steps {t}")
    grouped = steps.reshape(*steps.shape[:-2], t // skip, skip, 3)
    return compose_steps(grouped)


def relative_time(k):
    """Official time-shift conditioning: rel_t = k / 128 (k in frames, signed)."""
    return k / 128.0
