"""A robot-like exploration policy at 4 Hz: the trajectories of the embedded world's datasets.

Each agent drives forward at about ``METRIC_WAYPOINT_SPACING`` = 0.25 m per frame (1 m/s), its speed
drifting by +-30 %; it wanders with a smoothly varying turn rate, looks ahead along a fan of headings
and steers towards open space before it reaches a wall, slows down when the way ahead is short, turns
in place in dead ends, and now and then stops for a few frames. Every pose keeps ``ROBOT_RADIUS`` to
all walls and pillars, and no step is longer than 2 x ROBOT_RADIUS, so no step passes through a wall.
All agents of one map advance together (vectorised); a numpy Generator makes it deterministic.
"""
from __future__ import annotations

import numpy as np

from nwm.data.actions import compose, wrap_angle
from nwm.worlds.maps import WorldMap

METRIC_WAYPOINT_SPACING = 0.25   # m per frame
FPS = 4
ROBOT_RADIUS = 0.3               # m of clearance every pose keeps
MAX_STEP = 0.4                   # m per frame (< 2 ROBOT_RADIUS)
MAX_TURN = 0.35                  # rad per frame
LOOK_AHEAD = 2.0                 # m
_FAN = np.radians(np.arange(-90, 91, 18))                 # headings probed relative to yaw
_PROBES = np.arange(1, 7) * (LOOK_AHEAD / 6)              # distances probed along each heading
_STOP_PROBABILITY = 0.012        # per frame
_GAIN_RANGE = (0.8, 1.6)         # cruise speed / spacing: adapted so the mean step stays ~0.25 m
SPEED_FACTOR_RANGE = (0.7, 1.3)  # the slowly varying cruise speed factor
WANDER_DECAY, WANDER_STD = 0.85, 0.07  # the wander turn rate: w <- decay w + N(0, std), rad per frame


def free_run(world_map: WorldMap, poses: np.ndarray, radius: float = ROBOT_RADIUS) -> np.ndarray:
    """(N, len(_FAN)) free distance [m] along each fan heading from each pose, up to LOOK_AHEAD."""
    heading = poses[:, 2:3] + _FAN                                             # (N, F)
    direction = np.stack([np.cos(heading), np.sin(heading)], -1)               # (N, F, 2)
    points = poses[:, None, None, :2] + direction[:, :, None] * _PROBES[:, None]  # (N, F, P, 2)
    # A small margin keeps the chosen heading clear of grazing contacts.
    blocked = ~world_map.is_free(points, radius + 0.05)
    first = np.where(blocked.any(-1), blocked.argmax(-1), len(_PROBES))
    return np.concatenate([[0.0], _PROBES])[first]


def approach_poses(world_map: WorldMap, start, context_size: int,
                   spacing: float = METRIC_WAYPOINT_SPACING) -> np.ndarray:
    """Poses (ctx, 3) of the context frames behind a start pose, oldest first, the last the start itself: the
    robot drove straight to it at one ``spacing`` per frame, or stood still there if that approach would
    cross a wall (a start clicked with its back to one)."""
    start = np.asarray(start, np.float64)
    back = np.zeros((context_size, 3))
    back[:, 0] = -spacing * np.arange(context_size - 1, -1, -1)
    approach = compose(np.broadcast_to(start, back.shape), back)
    if not world_map.is_free(approach[:, :2], ROBOT_RADIUS).all():
        return np.repeat(start[None], context_size, 0)
    return approach


def explore(world_map: WorldMap, n_trajectories: int, steps: int, rng: np.random.Generator,
            start_poses: np.ndarray | None = None) -> np.ndarray:
    """(n_trajectories, steps, 3) collision-free poses (x, y, yaw) at 4 Hz from random free starts."""
    if steps < 1 or n_trajectories < 1:
        raise ValueError("explore needs at least one trajectory of at least one step")
    n = n_trajectories
    pose = (world_map.sample_free_poses(n, rng, clearance=ROBOT_RADIUS + 0.3)
            if start_poses is None else np.array(start_poses, np.float64).reshape(n, 3))
    if not world_map.is_free(pose[:, :2], ROBOT_RADIUS).all():
        raise ValueError(f"start poses must keep {ROBOT_RADIUS} m from walls and pillars")
    speed, turn = np.zeros(n), np.zeros(n)
    speed_factor, wander, gain = np.ones(n), np.zeros(n), np.full(n, 1.1)
    stop_left = np.zeros(n, int)
    turn_side = rng.choice([-1.0, 1.0], n)            # preferred side when boxed in
    out = np.empty((n, steps, 3))
    for t in range(steps):
        out[:, t] = pose
        # Slowly varying cruise speed and wander turn rate (Ornstein-Uhlenbeck style).
        speed_factor = np.clip(speed_factor + 0.1 * (1 - speed_factor) + rng.normal(0, 0.06, n), *SPEED_FACTOR_RANGE)
        wander = np.clip(WANDER_DECAY * wander + rng.normal(0, WANDER_STD, n), -0.3, 0.3)
        starting = (stop_left == 0) & (rng.random(n) < _STOP_PROBABILITY)
        stop_left = np.where(starting, rng.integers(2, 9, n), np.maximum(stop_left - 1, 0))

        run = free_run(world_map, pose)
        ahead = run[:, len(_FAN) // 2]
        # Prefer open headings, then ones close to where the agent wanders anyway.
        score = run - 0.4 * np.abs(_FAN - 2 * wander[:, None])
        best = _FAN[np.argmax(score, 1)]
        boxed = run.max(1) < 0.75
        target_turn = np.where(ahead >= LOOK_AHEAD, wander, np.clip(0.6 * best, -MAX_TURN, MAX_TURN))
        target_turn = np.where(boxed, turn_side * MAX_TURN, target_turn)
        target_speed = METRIC_WAYPOINT_SPACING * gain * speed_factor * np.clip((ahead - 0.2) / 1.0, 0.25, 1)
        target_speed = np.where(boxed, 0.0, target_speed)
        stopped = stop_left > 0
        target_speed = np.where(stopped, 0.0, target_speed)
        target_turn = np.where(stopped, 0.0, target_turn)

        turn = np.clip(turn + 0.5 * (target_turn - turn), -MAX_TURN, MAX_TURN)
        speed = np.clip(speed + 0.5 * (target_speed - speed), 0, MAX_STEP)
        heading = pose[:, 2] + turn / 2                # move along the arc's mean heading
        step = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], -1)
        new_xy = pose[:, :2] + step
        ok = world_map.is_free(new_xy, ROBOT_RADIUS) & world_map.is_free(pose[:, :2] + step / 2, ROBOT_RADIUS)
        speed = np.where(ok, speed, 0.0)
        # Slow-downs and stops cost distance: a slow integrator on the cruise speed makes it up.
        gain = np.clip(gain + 0.03 * (METRIC_WAYPOINT_SPACING - speed) / METRIC_WAYPOINT_SPACING, *_GAIN_RANGE)
        pose = np.concatenate([np.where(ok[:, None], new_xy, pose[:, :2]),
                               wrap_angle(pose[:, 2] + turn)[:, None]], 1)
    return out
