"""A route across a map, as NoMaD's topological map is one: the free-space shortest path from a start to a goal,
cut into nodes every ``spacing`` metres, each looking along the path (the route's goal images are the views from
its nodes). NoMaD's own maps keep one image a second of a person's drive; here the drive is the shortest path.

The path is searched on a grid over the map whose cells leave the robot's bumper clear of every wall, solid and
pillar (8-connected, Dijkstra), then shortened wherever a straight line stays clear (string pulling).
"""
from __future__ import annotations

import functools
import heapq
import math
from dataclasses import dataclass

import numpy as np

from nwm.worlds import ROBOT_RADIUS, WorldMap, make_map

CELL = 0.1                          # metres per grid cell
CLEARANCE = ROBOT_RADIUS + 0.05     # the bumper and a little more: a path that grazes a wall is not a route
LINE_STEP = 0.05                    # metres between the points a straight shortcut is checked at


class Unreachable(ValueError):
    """No free path joins the two poses (one of them is inside or against a wall, or they are walled apart)."""


@dataclass(frozen=True)
class Grid:
    """The map's free cells: ``free`` (H, W), cell (i, j) centred at origin + (j + 0.5, i + 0.5) * cell."""
    origin: tuple[float, float]
    cell: float
    free: np.ndarray

    def centre(self, ij) -> np.ndarray:
        ij = np.asarray(ij, np.float64)
        return np.stack([self.origin[0] + (ij[..., 1] + 0.5) * self.cell,
                         self.origin[1] + (ij[..., 0] + 0.5) * self.cell], -1)

    def index(self, xy) -> tuple[int, int]:
        j = int((xy[0] - self.origin[0]) / self.cell)
        i = int((xy[1] - self.origin[1]) / self.cell)
        return min(max(i, 0), self.free.shape[0] - 1), min(max(j, 0), self.free.shape[1] - 1)


@functools.lru_cache(maxsize=16)
def _grid_of(family: str, seed: int) -> Grid:
    return free_grid(make_map(family, seed))


def free_grid(world_map: WorldMap, cell: float = CELL, clearance: float = CLEARANCE) -> Grid:
    """The cells of ``world_map`` where a disc of ``clearance`` touches nothing."""
    xmin, ymin, xmax, ymax = world_map.bounds
    w, h = int(math.ceil((xmax - xmin) / cell)), int(math.ceil((ymax - ymin) / cell))
    grid = Grid((float(xmin), float(ymin)), cell, np.zeros((h, w), bool))
    ii, jj = np.mgrid[0:h, 0:w]
    centres = grid.centre(np.stack([ii, jj], -1)).reshape(-1, 2)
    free = np.concatenate([world_map.is_free(chunk, clearance) for chunk in np.array_split(centres, 16)])
    return Grid(grid.origin, cell, free.reshape(h, w))


def grid_of(world_map: WorldMap) -> Grid:
    """The free grid of a map made by ``make_map`` (cached: planning asks for it once per episode)."""
    return _grid_of(world_map.family, int(world_map.seed))


_NEIGHBOURS = [(di, dj, math.hypot(di, dj)) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]


def distances_from(grid: Grid, source: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Path length in metres from cell ``source`` to every cell (inf where unreachable) and each cell's
    predecessor on a shortest path (flat index, -1 for none). A diagonal step needs both cells beside it free, so
    no path cuts a wall's corner."""
    h, w = grid.free.shape
    dist = np.full(h * w, np.inf)
    prev = np.full(h * w, -1, np.int64)
    free = grid.free.ravel()
    start = source[0] * w + source[1]
    dist[start] = 0.0
    heap = [(0.0, start)]
    while heap:
        d, k = heapq.heappop(heap)
        if d > dist[k]:
            continue
        i, j = divmod(k, w)
        for di, dj, length in _NEIGHBOURS:
            ni, nj = i + di, j + dj
            if not (0 <= ni < h and 0 <= nj < w):
                continue
            n = ni * w + nj
            if not free[n] or (di and dj and not (free[i * w + nj] and free[ni * w + j])):
                continue
            nd = d + length * grid.cell
            if nd < dist[n]:
                dist[n], prev[n] = nd, k
                heapq.heappush(heap, (nd, n))
    return dist.reshape(h, w), prev


def nearest_free_cell(grid: Grid, xy) -> tuple[int, int]:
    """The free cell nearest ``xy`` (a pose a little closer to a wall than the grid's clearance still has one)."""
    i, j = grid.index(xy)
    if grid.free[i, j]:
        return i, j
    free = np.argwhere(grid.free)
    if not len(free):
        raise Unreachable("the map has no free cell")
    k = np.argmin(((grid.centre(free) - np.asarray(xy[:2])) ** 2).sum(-1))
    if np.linalg.norm(grid.centre(free[k]) - np.asarray(xy[:2])) > 2 * grid.cell + CLEARANCE:
        raise Unreachable(f"({xy[0]:.2f}, {xy[1]:.2f}) is inside or against a wall")
    return int(free[k][0]), int(free[k][1])


def clear_line(world_map: WorldMap, a, b, clearance: float = ROBOT_RADIUS) -> bool:
    """Whether the robot's bumper passes from ``a`` to ``b`` in a straight line without touching anything."""
    n = max(2, int(math.ceil(np.linalg.norm(np.subtract(b, a)) / LINE_STEP)) + 1)
    points = np.linspace(a, b, n)
    return bool(world_map.is_free(points, clearance).all())


def shortest_path(world_map: WorldMap, start_xy, goal_xy) -> np.ndarray:
    """(P, 2) the shortest free path from ``start_xy`` to ``goal_xy``, as few straight legs as stay clear;
    raises :class:`Unreachable`."""
    for name, xy in (("start", start_xy), ("goal", goal_xy)):
        if not world_map.is_free(np.asarray(xy[:2])[None])[0]:
            raise Unreachable(f"the {name} ({xy[0]:.2f}, {xy[1]:.2f}) is inside a wall or off the map")
    grid = grid_of(world_map)
    source, target = nearest_free_cell(grid, start_xy), nearest_free_cell(grid, goal_xy)
    dist, prev = distances_from(grid, source)
    if not np.isfinite(dist[target]):
        raise Unreachable(f"no free path from ({start_xy[0]:.2f}, {start_xy[1]:.2f}) to "
                          f"({goal_xy[0]:.2f}, {goal_xy[1]:.2f}) on {world_map.name}")
    w = grid.free.shape[1]
    cells, k = [], target[0] * w + target[1]
    while k != -1:
        cells.append(divmod(int(k), w))
        k = prev[k]
    points = np.concatenate([[start_xy[:2]], grid.centre(cells[::-1]), [goal_xy[:2]]])
    return pull_string(world_map, points)


def pull_string(world_map: WorldMap, points: np.ndarray) -> np.ndarray:
    """The polyline ``points`` with every run that a straight clear line can replace replaced (greedy)."""
    out, i = [points[0]], 0
    while i < len(points) - 1:
        j = len(points) - 1
        while j > i + 1 and not clear_line(world_map, points[i], points[j]):
            j -= 1
        out.append(points[j])
        i = j
    return np.asarray(out)


def path_length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


@dataclass(frozen=True)
class Route:
    """``nodes`` (N, 3) poses every ``spacing`` metres along ``path`` (P, 2), the first at the start, the last
    the goal pose (the one before it up to 1.5 ``spacing`` away); each node looks toward the next. ``length`` the path's length in metres."""
    nodes: np.ndarray
    path: np.ndarray
    length: float
    spacing: float


def make_route(world_map: WorldMap, start, goal, spacing: float) -> Route:
    """The route from pose ``start`` to pose ``goal`` (x, y, yaw): nodes every ``spacing`` m of the shortest path."""
    if spacing <= 0:
        raise ValueError(f"the route's spacing must be positive, got {spacing}")
    path = shortest_path(world_map, np.asarray(start, np.float64), np.asarray(goal, np.float64))
    legs = np.linalg.norm(np.diff(path, axis=0), axis=1)
    along = np.concatenate([[0.0], np.cumsum(legs)])
    length = float(along[-1])
    stations = np.append(np.arange(0.0, length, spacing), length)
    if len(stations) > 1 and length - stations[-2] < spacing / 2:   # no node a few centimetres before the goal
        stations = np.delete(stations, -2)
    xy = np.stack([np.interp(stations, along, path[:, 0]), np.interp(stations, along, path[:, 1])], -1)
    heading = np.arctan2(np.diff(xy[:, 1]), np.diff(xy[:, 0])) if len(xy) > 1 else np.zeros(0)
    yaw = np.append(heading, goal[2])
    return Route(np.concatenate([xy, yaw[:, None]], 1), path, length, float(spacing))
