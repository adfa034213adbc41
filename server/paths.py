"""A drawn polyline -> per-step metric actions (docs/design.md, Explorer details).

The polyline (start position, then the waypoints) is resampled at one step length per frame
(``metric_waypoint_spacing`` x ``speed``); each resampled pose heads along the polyline's tangent there.
Every pose conversion goes through ``nwm.data.actions``.
"""
from __future__ import annotations

import numpy as np

from nwm.data import actions as A


def resample_polyline(points: np.ndarray, step: float, max_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 2) -> positions (T, 2) every ``step`` metres along it (the first point excluded) and
    the tangent heading (T,) at each; T = floor(length / step), at most ``max_steps``."""
    points = np.asarray(points, np.float64).reshape(-1, 2)
    if step <= 0:
        raise ValueError("step length must be positive")
    seg = np.diff(points, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    keep = lengths > 1e-9
    seg, lengths, starts = seg[keep], lengths[keep], points[:-1][keep]
    if len(seg) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    n = min(int(np.floor(cum[-1] / step + 1e-9)), max_steps)
    s = step * np.arange(1, n + 1)
    idx = np.clip(np.searchsorted(cum, s, side="left") - 1, 0, len(seg) - 1)
    frac = (s - cum[idx]) / lengths[idx]
    xy = starts[idx] + frac[:, None] * seg[idx]
    heading = np.arctan2(seg[idx, 1], seg[idx, 0])
    return xy, heading


def polyline_to_steps(start, waypoints, spacing: float, speed: float = 1.0, max_steps: int = 64,
                      multiple_of: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Start pose (3,) and waypoints (M, 2) [m] -> (steps (T, 3) metric per-step relative poses, each
    w.r.t. the previous pose; poses (T, 3) world poses). T is cut to a multiple of ``multiple_of``."""
    start = np.asarray(start, np.float64).reshape(3)
    waypoints = np.asarray(waypoints, np.float64).reshape(-1, 2)
    pts = np.concatenate([start[None, :2], waypoints], 0)
    xy, heading = resample_polyline(pts, spacing * speed, max_steps)
    t = (len(xy) // multiple_of) * multiple_of
    xy, heading = xy[:t], heading[:t]
    poses = np.concatenate([xy, A.wrap_angle(heading)[:, None]], 1)
    prev = np.concatenate([start[None], poses[:-1]], 0)
    steps = A.relative_pose(prev, poses)
    return steps, poses


def steps_to_poses(start, steps) -> np.ndarray:
    """World poses (T, 3) reached by applying metric per-step relative poses (T, 3) from ``start``."""
    return A.integrate(np.asarray(start, np.float64), np.asarray(steps, np.float64))


def model_actions(steps, spacing: float) -> np.ndarray:
    """The official normalised action of each metric step (what the model is given per step)."""
    return A.metric_to_action(np.asarray(steps, np.float64), spacing)


def zone_violations(steps, poses, rects, circles) -> list[int]:
    """Indices of the steps (T, 3) of a drawn path whose segment, ending at poses (T, 3), enters a forbidden
    rectangle [xmin, ymin, xmax, ymax] or circle [cx, cy, r]: the planners' rules (nwm.planning)."""
    import torch
    from nwm.planning import forbidden_zones, violating_steps
    rules = forbidden_zones(rects, circles)
    if not rules or not len(steps):
        return []
    as_batch = lambda a: torch.as_tensor(np.asarray(a, np.float64).reshape(1, -1, 3))
    return np.flatnonzero(violating_steps(as_batch(steps), as_batch(poses), rules)[0].numpy()).tolist()


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def wall_frames(start, poses, world_map) -> list[int]:
    """Indices of the frames (poses (T, 3)) of a drawn path that stand inside a wall, a pillar or outside the
    map, or whose step from the previous pose (``start`` for the first) crosses a wall face or a pillar: the
    oracle renders the wall there, so their truth shows the inside of the wall."""
    poses = np.asarray(poses, np.float64).reshape(-1, 3)
    if not len(poses):
        return []
    ends = poses[:, :2]
    begins = np.concatenate([np.asarray(start, np.float64).reshape(-1)[None, :2], ends[:-1]], 0)
    bad = ~world_map.is_free(ends)
    d = (ends - begins)[:, None, :]                                    # (T, 1, 2) the steps
    if len(world_map.segments):
        a, b = world_map.segments[None, :, :2], world_map.segments[None, :, 2:]   # (1, S, 2) the wall faces
        e, r = b - a, a - begins[:, None, :]
        den = _cross(d[..., 0], d[..., 1], e[..., 0], e[..., 1])
        safe = np.where(np.abs(den) < 1e-12, 1.0, den)
        t = _cross(r[..., 0], r[..., 1], e[..., 0], e[..., 1]) / safe  # along the step
        u = _cross(r[..., 0], r[..., 1], d[..., 0], d[..., 1]) / safe  # along the wall face
        bad |= ((np.abs(den) >= 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)).any(1)
    if len(world_map.cylinders):
        c, radius = world_map.cylinders[None, :, :2], world_map.cylinders[None, :, 2]
        w = c - begins[:, None, :]
        length2 = np.maximum((d ** 2).sum(-1), 1e-12)
        s = np.clip((w * d).sum(-1) / length2, 0.0, 1.0)[..., None]    # the step's point nearest each pillar
        bad |= (np.hypot(*(w - s * d).transpose(2, 0, 1)) < radius).any(1)
    return np.flatnonzero(bad).tolist()


def wall_warning(n_bad: int, n_frames: int) -> str:
    """The path's wall crossings in words (the page and the scene say it alike)."""
    if not n_bad:
        return ""
    verb = "is" if n_bad == 1 else "are"
    return (f"{n_bad} of {n_frames} frames {verb} inside or across a wall; their truth shows the wall. "
            "Move the waypoints into free space.")
