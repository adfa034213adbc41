"""A drawn polyline -> per-step metric actions (docs/explorer.md, Explorer details).

The polyline (start position, then the waypoints) is resampled at one step length per frame
(``metric_waypoint_spacing`` x ``speed``); each resampled pose heads along the polyline's tangent there.
Every pose conversion goes through ``nwm.data.actions``; every move in a world through ``nwm.worlds.move``
(``walk``): the truth of a path is where the robot really gets to, stopped or slid by walls.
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


def walk(world_map, start, poses) -> tuple[np.ndarray, np.ndarray]:
    """Where a robot told to go to each of the poses (T, 3) in turn from ``start`` really stands (T, 3), and which
    moves bumped something (T,): ``nwm.worlds.move_along`` in a world (it stops at walls or slides along them);
    without a map (a dataset, an image) the poses as they are."""
    poses = np.asarray(poses, np.float64).reshape(-1, 3)
    if world_map is None:
        return poses, np.zeros(len(poses), bool)
    from nwm.worlds import move_along
    return move_along(world_map, start, poses)


def wall_frames(start, poses, world_map) -> list[int]:
    """Indices of the frames (poses (T, 3)) of a drawn path at which the robot, driven along it from ``start``,
    bumps a wall, a pillar or the map's bounds: it stops or slides there, so its truth stands where it really is,
    off the drawn pose (which the model imagines)."""
    return np.flatnonzero(walk(world_map, start, poses)[1]).tolist()


def at_world_speed(delta, k: int, spacing: float) -> tuple[np.ndarray, float, bool]:
    """A live-drive step (dx, dy, dyaw) over ``k`` frames as the world executes it: its translation cut to k
    frames' ``spacing`` (the recorded speed: 0.25 m a frame at 4 Hz is 1 m/s), its turn as asked. Returns the step,
    that longest move [m] and whether the step was cut to it."""
    delta = np.asarray(delta, np.float64).reshape(3)
    longest, length = k * spacing, float(np.hypot(delta[0], delta[1]))
    if length <= longest:
        return delta, longest, False
    return np.array([*(delta[:2] * (longest / length)), delta[2]]), longest, True


def wall_warning(n_bad: int, n_frames: int) -> str:
    """A path's bumps into walls in words (the page, the scene and a rollout's warning say it alike)."""
    if not n_bad:
        return ""
    return (f"The robot was stopped by a wall at {n_bad} of {n_frames} frames: it stops or slides along walls, as "
            "a bumper would, so the truth shows where it really stands while the model imagines the path as given.")


def support_warning(off: list[int], n_frames: int, radius_m: float) -> str:
    """A path that leaves the recorded poses of a dataset with no map, in words (no truth exists out there)."""
    if not off:
        return ""
    return (f"The path leaves the recorded poses at {len(off)} of {n_frames} frames (from frame {off[0] + 1}): no "
            f"frame was recorded within {radius_m:.2f} m of them, so their truth is only the nearest recorded frame "
            "and the model imagines beyond its data.")
