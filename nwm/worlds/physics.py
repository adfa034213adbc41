"""Moving a pose in the embedded world: the one place that decides where a robot ends up when it is told to go
somewhere (live drive, the truth of a rollout, navigation).

The robot is a disc of ``ROBOT_RADIUS`` with a bumper: it moves in sub-steps no longer than radius / 2, so that no
sub-step can jump a wall face (a sub-step that crossed one would end within radius / 2 of it, where it is not free),
and only ever stands where the disc touches nothing. A sub-step that would touch a wall, a solid, a pillar or the
map's bounds goes as far as it can, then slides: the rest of it loses its component into the surface (the surface's
normal is the gradient of the distance field). A slide that is blocked too (a corner) stops the move there.
A start placed with its bumper already pressed into something may move anywhere that presses it no further; a start
inside a wall, a solid, a pillar or off the map (or within STUCK_CLEARANCE of a surface) cannot move at all.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nwm.worlds.explore import ROBOT_RADIUS
from nwm.worlds.maps import WorldMap

CONTACT_TOLERANCE = 1e-3   # m: how close to a contact a blocked sub-step gets (bisection)
STUCK_CLEARANCE = 0.01     # m: a start nearer than this to a surface counts as inside it (so sub-steps stay >= 5 mm)
_GRADIENT_H = 1e-4         # m: the central-difference step of the distance field's gradient


@dataclass(frozen=True)
class Moved:
    pose: np.ndarray      # (3,) x, y, yaw after the move
    collided: bool        # the move met a wall, solid, pillar or the map's bounds (it stopped or slid)
    travelled: float      # metres actually moved


def clearance(world_map: WorldMap, xy) -> np.ndarray:
    """Distance [m] from points (..., 2) to the nearest wall face, pillar or edge of the map's bounds (the bounds
    count as a wall: a map's own distance field leaves them out)."""
    xy = np.asarray(xy, np.float64)
    xmin, ymin, xmax, ymax = world_map.bounds
    to_bounds = np.minimum.reduce([xy[..., 0] - xmin, xmax - xy[..., 0], xy[..., 1] - ymin, ymax - xy[..., 1]])
    return np.minimum(world_map.distance(xy), to_bounds)


def _bumper(world_map: WorldMap, xy, radius: float) -> float:
    """The clearance a move from ``xy`` keeps: ``radius``, or a pressed start's own clearance (the nanometre absorbs
    rounding along the surface it slides on); 0 inside a wall, a solid, a pillar or off the map."""
    if world_map.inside_solid(xy):
        return 0.0
    c = float(clearance(world_map, xy))
    return radius if c > radius else c - 1e-9


def _free(world_map: WorldMap, xy, bumper: float) -> bool:
    return bool(~world_map.inside_solid(xy) & (clearance(world_map, xy) > bumper))


def _normal(world_map: WorldMap, xy) -> np.ndarray:
    """The unit normal of the nearest surface at a free point: the distance field's gradient (zero where flat)."""
    h = _GRADIENT_H
    probes = xy + np.array([[h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
    d = clearance(world_map, probes)
    g = np.array([d[0] - d[1], d[2] - d[3]])
    norm = np.hypot(*g)
    return g / norm if norm > 0 else g


def _advance(world_map: WorldMap, xy, step, bumper: float) -> tuple[np.ndarray, bool]:
    """From a free point, the farthest free point along ``step`` (no longer than bumper / 2: it jumps no face) to
    within CONTACT_TOLERANCE, and whether something blocked it."""
    if _free(world_map, xy + step, bumper):
        return xy + step, False
    lo, hi = 0.0, 1.0                       # the fraction of the step known free / known blocked
    length = np.hypot(*step)
    while (hi - lo) * length > CONTACT_TOLERANCE:
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if _free(world_map, xy + mid * step, bumper) else (lo, mid)
    return xy + lo * step, True


def _sub_step(world_map: WorldMap, xy, step, bumper: float) -> tuple[np.ndarray, bool, bool]:
    """One sub-step from a free point: (where it ends, whether it touched something, whether it stopped)."""
    reached, blocked = _advance(world_map, xy, step, bumper)
    if not blocked:
        return reached, False, False
    rest = step - (reached - xy)
    n = _normal(world_map, reached)
    slide = rest - min(float(rest @ n), 0.0) * n     # drop the part of the motion into the surface
    if np.hypot(*slide) < 1e-6 * np.hypot(*step):    # head-on: nothing to slide along
        return reached, True, True
    slid, stuck = _advance(world_map, reached, slide, bumper)
    return slid, True, stuck


def move(world_map: WorldMap, pose, target, radius: float = ROBOT_RADIUS) -> Moved:
    """Move from pose (x, y, yaw) toward target (x, y, yaw) in the world frame, as a robot with a bumper of `radius`:
    in sub-steps no longer than radius/2; a sub-step that would touch something slides along it (the motion's
    component along the surface, found from the distance field's gradient) and, if that too is blocked, stops there.
    The yaw always turns to the target's. A start inside a wall, a solid or a pillar stays put and counts as a
    collision; one whose bumper is already pressed (nearer than `radius`) moves as long as it presses no further."""
    if radius <= 0:
        raise ValueError(f"the robot's radius must be positive, got {radius}")
    pose, target = np.asarray(pose, np.float64).reshape(3), np.asarray(target, np.float64).reshape(3)
    xy = pose[:2]
    bumper = _bumper(world_map, xy, radius)
    if bumper < STUCK_CLEARANCE:
        return Moved(np.array([*xy, target[2]]), True, 0.0)
    delta = target[:2] - xy
    n = int(np.ceil(np.hypot(*delta) / (bumper / 2)))
    step, travelled, collided = delta / max(n, 1), 0.0, False
    for _ in range(n):
        reached, touched, stopped = _sub_step(world_map, xy, step, bumper)
        travelled += float(np.hypot(*(reached - xy)))
        xy, collided = reached, collided or touched
        if stopped:
            break
    if not collided:            # a free move is exact: no rounding from summing its sub-steps
        return Moved(target.copy(), False, float(np.hypot(*delta)))
    return Moved(np.array([*xy, target[2]]), True, travelled)


def move_along(world_map: WorldMap, start, targets, radius: float = ROBOT_RADIUS) -> tuple[np.ndarray, np.ndarray]:
    """Each target (T, 3) in turn from where the last move ended: the poses reached (T, 3) and whether each move
    collided (T,)."""
    targets = np.asarray(targets, np.float64).reshape(-1, 3)
    poses, collided = np.empty_like(targets), np.zeros(len(targets), bool)
    pose = np.asarray(start, np.float64).reshape(3)
    for i, target in enumerate(targets):
        moved = move(world_map, pose, target, radius)
        pose, poses[i], collided[i] = moved.pose, moved.pose, moved.collided
    return poses, collided
