"""Procedural maps of the embedded world: wall faces, solid blocks and pillars on the ground plane.

A map is a 2D plan in metres (world frame, docs/design.md, Poses): walls are solid axis-aligned rectangles
(``solids``) whose visible boundary is a list of wall faces (``segments``, x0 y0 x1 y1), each face
with a colour index into ``PALETTE``; pillars are vertical cylinders (x, y, radius) with a lower and
an upper colour. Everything stands on the floor and is ``WALL_HEIGHT`` tall (see ``render``).

Learnability at 64x64 decides the look (docs/design.md, Learnability): no fine textures; every
wall face carries one of a few clearly different saturated colours, faces of one place differ from
each other, pillars are big and two-coloured, so that places can be told apart.

Families (``FAMILIES``): ``rooms`` (a grid of rooms of 4-7 m, some rows/columns narrow corridors,
joined by doorways and open passages), ``yard`` (an open walled area with pillars, boxes and
free-standing walls), ``maze`` (a braided grid maze with 2 m cells, i.e. 1.8 m wide corridors).

Seeds: a seed defines a map of a family deterministically (``make_map``). Train and held-out maps are
disjoint by seed: ``TRAIN_SEEDS`` = [0, 1_000_000), ``HELDOUT_SEEDS`` = [1_000_000, 2_000_000);
``split_of(seed)`` names the split of a seed.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nwm.fileio import atomic_write_bytes

FAMILIES = ("rooms", "yard", "maze")
TRAIN_SEEDS = range(0, 1_000_000)
HELDOUT_SEEDS = range(1_000_000, 2_000_000)

# Clearly different saturated colours (RGB). Wall faces and pillars index into it.
PALETTE = np.array([
    (215, 48, 39),    # 0 red
    (244, 140, 30),   # 1 orange
    (240, 215, 50),   # 2 yellow
    (130, 200, 40),   # 3 lime
    (30, 140, 60),    # 4 green
    (30, 180, 170),   # 5 teal
    (70, 170, 235),   # 6 sky blue
    (40, 60, 190),    # 7 blue
    (125, 60, 200),   # 8 purple
    (220, 60, 170),   # 9 magenta
    (250, 170, 190),  # 10 pink
    (130, 75, 40),    # 11 brown
    (235, 235, 230),  # 12 white (door frames)
], np.uint8)
WALL_COLOURS = np.arange(12)   # colours a wall face may take
DOOR_FRAME = 12
FLOOR_RGB = {"rooms": (150, 130, 105), "yard": (95, 125, 75), "maze": (120, 120, 130)}

WALL_THICKNESS = 0.2  # metres; rooms and maze walls


@dataclass
class WorldMap:
    """A map: ``segments`` (S, 4) wall faces x0 y0 x1 y1 [m]; ``segment_colors`` (S,) PALETTE indices;
    ``solids`` (K, 4) blocked rectangles xmin ymin xmax ymax; ``cylinders`` (C, 3) pillars x y radius;
    ``cylinder_colors`` (C, 2) PALETTE indices (lower half, upper half); ``bounds`` xmin ymin xmax ymax;
    ``floor_rgb`` the floor's base colour."""

    name: str
    family: str
    seed: int
    bounds: np.ndarray
    segments: np.ndarray
    segment_colors: np.ndarray
    solids: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    cylinders: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    cylinder_colors: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    floor_rgb: tuple = (128, 128, 128)

    def __post_init__(self):
        self.bounds = np.asarray(self.bounds, np.float64).reshape(4)
        self.segments = np.asarray(self.segments, np.float64).reshape(-1, 4)
        self.segment_colors = np.asarray(self.segment_colors, np.int64).reshape(-1)
        self.solids = np.asarray(self.solids, np.float64).reshape(-1, 4)
        self.cylinders = np.asarray(self.cylinders, np.float64).reshape(-1, 3)
        self.cylinder_colors = np.asarray(self.cylinder_colors, np.int64).reshape(-1, 2)
        self.floor_rgb = tuple(int(c) for c in self.floor_rgb)
        if len(self.segment_colors) != len(self.segments):
            raise ValueError(f"map {self.name}: {len(self.segments)} segments but "
                             f"{len(self.segment_colors)} segment colours")
        if len(self.cylinder_colors) != len(self.cylinders):
            raise ValueError(f"map {self.name}: {len(self.cylinders)} cylinders but "
                             f"{len(self.cylinder_colors)} cylinder colours")

    # --- colours -------------------------------------------------------------------------------
    def segment_rgb(self) -> np.ndarray:
        """(S, 3) uint8 colour of each wall face."""
        return PALETTE[self.segment_colors]

    def cylinder_rgb(self) -> np.ndarray:
        """(C, 2, 3) uint8 lower and upper colour of each pillar."""
        return PALETTE[self.cylinder_colors]

    # --- collision queries ---------------------------------------------------------------------
    def distance(self, xy) -> np.ndarray:
        """Distance [m] from points (..., 2) to the nearest wall face or pillar surface; negative
        inside a pillar. Points inside solid walls are not detected here: use ``is_free``."""
        xy = np.asarray(xy, np.float64)
        px, py = xy.reshape(-1, 2)[:, 0:1], xy.reshape(-1, 2)[:, 1:2]
        best = np.full(len(px), np.inf)
        if len(self.segments):
            ax, ay, bx, by = self.segments.T
            ex, ey = bx - ax, by - ay
            rx, ry = px - ax, py - ay                                          # (P, S)
            t = np.clip((rx * ex + ry * ey) / np.maximum(ex * ex + ey * ey, 1e-12), 0.0, 1.0)
            dx, dy = rx - t * ex, ry - t * ey
            best = np.sqrt((dx * dx + dy * dy).min(1))
        if len(self.cylinders):
            cx, cy, r = self.cylinders.T
            d = np.sqrt((px - cx) ** 2 + (py - cy) ** 2) - r
            best = np.minimum(best, d.min(1))
        return best.reshape(xy.shape[:-1])

    def inside_solid(self, xy) -> np.ndarray:
        """Whether points (..., 2) lie inside a solid wall rectangle or outside the map bounds."""
        xy = np.asarray(xy, np.float64)
        x, y = xy[..., 0:1], xy[..., 1:2]
        s = self.solids
        inside = ((x >= s[:, 0]) & (x <= s[:, 2]) & (y >= s[:, 1]) & (y <= s[:, 3])).any(-1)
        xmin, ymin, xmax, ymax = self.bounds
        outside = (x[..., 0] <= xmin) | (x[..., 0] >= xmax) | (y[..., 0] <= ymin) | (y[..., 0] >= ymax)
        return inside | outside

    def is_free(self, xy, radius: float = 0.0) -> np.ndarray:
        """Whether a disc of ``radius`` [m] at each point (..., 2) touches nothing (batched)."""
        return ~self.inside_solid(xy) & (self.distance(xy) > radius)

    def sample_free_poses(self, n: int, rng: np.random.Generator, clearance: float = 0.6) -> np.ndarray:
        """(n, 3) poses uniformly over the free space with ``clearance`` [m] to everything, yaw uniform."""
        xmin, ymin, xmax, ymax = self.bounds
        found = []
        for _ in range(1000):
            xy = rng.uniform((xmin, ymin), (xmax, ymax), size=(max(4 * n, 64), 2))
            found.extend(xy[self.is_free(xy, clearance)])
            if len(found) >= n:
                break
        else:
            raise RuntimeError(f"map {self.name} has no free space with {clearance} m clearance")
        xy = np.asarray(found[:n])
        return np.concatenate([xy, rng.uniform(-np.pi, np.pi, (n, 1))], 1)

    # --- serialisation -------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """A JSON-able description (the palette is included so a reader needs no code to draw it)."""
        return {
            "name": self.name, "family": self.family, "seed": int(self.seed),
            "bounds": self.bounds.tolist(), "segments": self.segments.tolist(),
            "segment_colors": self.segment_colors.tolist(), "solids": self.solids.tolist(),
            "cylinders": self.cylinders.tolist(), "cylinder_colors": self.cylinder_colors.tolist(),
            "floor_rgb": list(self.floor_rgb), "palette": PALETTE.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "WorldMap":
        if d.get("palette", PALETTE.tolist()) != PALETTE.tolist():
            raise ValueError(f"map {d.get('name')!r} was made with another colour palette; "
                             "regenerate it with this version of nwm.worlds")
        keys = ("name", "family", "seed", "bounds", "segments", "segment_colors", "solids",
                "cylinders", "cylinder_colors", "floor_rgb")
        missing = [k for k in keys if k not in d]
        if missing:
            raise ValueError(f"map description lacks {missing}")
        return cls(**{k: d[k] for k in keys})

    def save_json(self, path) -> None:
        atomic_write_bytes(Path(path), json.dumps(self.to_dict()).encode())

    @classmethod
    def load_json(cls, path) -> "WorldMap":
        return cls.from_dict(json.loads(Path(path).read_text()))


def split_of(seed: int) -> str:
    """'train' or 'heldout': the split a map seed belongs to."""
    if seed in TRAIN_SEEDS:
        return "train"
    if seed in HELDOUT_SEEDS:
        return "heldout"
    raise ValueError(f"map seed {seed} is in neither TRAIN_SEEDS {TRAIN_SEEDS} nor HELDOUT_SEEDS "
                     f"{HELDOUT_SEEDS}")


def map_name(family: str, seed: int) -> str:
    return f"{family}_{seed:07d}"


def make_map(family: str, seed: int) -> WorldMap:
    """The map of ``family`` with ``seed`` (deterministic: same arguments, same map)."""
    if family not in FAMILIES:
        raise ValueError(f"unknown map family {family!r}; choose one of {FAMILIES}")
    split_of(seed)  # validates the seed range
    rng = np.random.default_rng([FAMILIES.index(family), seed])
    solids, extra_lines, colour_fn, cylinders, cyl_colours = _GENERATORS[family](rng)
    segments, colours = _faces_of_union(solids, extra_lines, colour_fn)
    bounds = (solids[:, 0].min(), solids[:, 1].min(), solids[:, 2].max(), solids[:, 3].max())
    return WorldMap(map_name(family, seed), family, seed, bounds, segments, colours, solids,
                    cylinders, cyl_colours, FLOOR_RGB[family])


# --- geometry: the visible faces of a union of rectangles --------------------------------------------
def _faces_of_union(solids: np.ndarray, extra_lines, colour_fn):
    """Boundary faces of the union of rectangles ``solids`` that face free space inside the map.

    The plane is cut on every rectangle edge (and on ``extra_lines`` = (xs, ys), where colours
    change); each unit face between a solid and a free cell gets ``colour_fn(points, normals)``
    (a point just outside the face, its outward normal); collinear unit faces of one colour merge.
    """
    xs = np.unique(np.concatenate([solids[:, [0, 2]].ravel(), extra_lines[0]]))
    ys = np.unique(np.concatenate([solids[:, [1, 3]].ravel(), extra_lines[1]]))
    xs = xs[(xs >= solids[:, 0].min()) & (xs <= solids[:, 2].max())]
    ys = ys[(ys >= solids[:, 1].min()) & (ys <= solids[:, 3].max())]
    cx, cy = (xs[:-1] + xs[1:]) / 2, (ys[:-1] + ys[1:]) / 2
    occ = ((cx[:, None, None] >= solids[:, 0]) & (cx[:, None, None] <= solids[:, 2])
           & (cy[None, :, None] >= solids[:, 1]) & (cy[None, :, None] <= solids[:, 3])).any(-1)
    occ = np.pad(occ, 1, constant_values=True)  # outside the map counts as solid: no outer faces
    segments, colours = [], []
    for axis in (0, 1):
        a = occ if axis == 0 else occ.T            # a[i, j]: i across the face line, j along it
        lines, along = (xs, ys) if axis == 0 else (ys, xs)
        lo, hi = a[:-1, 1:-1], a[1:, 1:-1]         # cells before / after each face line
        for normal_sign, mask in ((-1.0, ~lo & hi), (1.0, lo & ~hi)):
            i, j = np.nonzero(mask)
            if not len(i):
                continue
            mid_along = (along[j] + along[j + 1]) / 2
            points = np.zeros((len(i), 2))
            normals = np.zeros((len(i), 2))
            points[:, axis] = lines[i] + normal_sign * 1e-3
            points[:, 1 - axis] = mid_along
            normals[:, axis] = normal_sign
            c = np.asarray(colour_fn(points, normals), np.int64)
            order = np.lexsort((j, i))
            i, j, c = i[order], j[order], c[order]
            # A run continues while the line, the colour and adjacency along the line persist.
            new_run = np.ones(len(i), bool)
            new_run[1:] = (i[1:] != i[:-1]) | (j[1:] != j[:-1] + 1) | (c[1:] != c[:-1])
            starts = np.nonzero(new_run)[0]
            ends = np.append(starts[1:], len(i)) - 1
            for s, e in zip(starts, ends):
                p0, p1 = np.zeros(2), np.zeros(2)
                p0[axis] = p1[axis] = lines[i[s]]
                p0[1 - axis], p1[1 - axis] = along[j[s]], along[j[e] + 1]
                segments.append((*p0, *p1))
                colours.append(c[s])
    return np.array(segments, np.float64).reshape(-1, 4), np.array(colours, np.int64)


def _distinct_colours(rng, n: int, shape=()) -> np.ndarray:
    """Arrays of ``n`` mutually different wall colours (one draw per element of ``shape``)."""
    draws = [rng.choice(WALL_COLOURS, n, replace=False) for _ in range(int(np.prod(shape, dtype=int)))]
    return np.array(draws, np.int64).reshape(*shape, n)


def _side_index(normals) -> np.ndarray:
    """Which side of a cell a face is on, from the face's outward normal into that cell:
    0 west (+x normal), 1 east, 2 south (+y normal), 3 north."""
    return np.select([normals[:, 0] > 0.5, normals[:, 0] < -0.5, normals[:, 1] > 0.5], [0, 1, 2], 3)


def _spanning_edges(rng, nx: int, ny: int, extra_fraction: float):
    """Edges between grid cells: a random spanning tree (connected) plus a fraction of the rest."""
    edges = [((i, j), (i + 1, j)) for i in range(nx - 1) for j in range(ny)]
    edges += [((i, j), (i, j + 1)) for i in range(nx) for j in range(ny - 1)]
    order = rng.permutation(len(edges))
    parent = {(i, j): (i, j) for i in range(nx) for j in range(ny)}

    def root(c):
        while parent[c] != c:
            parent[c] = parent[parent[c]]
            c = parent[c]
        return c

    chosen = set()
    for k in order:
        a, b = edges[k]
        if root(a) != root(b):
            parent[root(a)] = root(b)
            chosen.add(edges[k])
    rest = [edges[k] for k in order if edges[k] not in chosen]
    chosen.update(rest[: int(round(extra_fraction * len(rest)))])
    return chosen


def _grid_walls(xs, ys, open_edges, door_of, t=WALL_THICKNESS):
    """Rectangles for the walls of a grid of cells with boundaries ``xs``, ``ys``: the outer wall and
    every inner wall, minus the passage ``door_of(edge)`` = (lo, hi) along the wall (or None)."""
    x0, x1, y0, y1 = xs[0], xs[-1], ys[0], ys[-1]
    rects = [(x0 - t, y0 - t, x1 + t, y0), (x0 - t, y1, x1 + t, y1 + t),
             (x0 - t, y0, x0, y1), (x1, y0, x1 + t, y1)]
    nx, ny = len(xs) - 1, len(ys) - 1
    for i in range(nx):
        for j in range(ny):
            for di, dj in ((1, 0), (0, 1)):
                if i + di >= nx or j + dj >= ny:
                    continue
                edge = ((i, j), (i + di, j + dj))
                if di:  # vertical wall at x = xs[i+1] from ys[j] to ys[j+1]
                    line, lo, hi = xs[i + 1], ys[j] - t / 2, ys[j + 1] + t / 2
                else:
                    line, lo, hi = ys[j + 1], xs[i] - t / 2, xs[i + 1] + t / 2
                pieces = [(lo, hi)]
                if edge in open_edges:
                    gap = door_of(edge)
                    pieces = [(lo, gap[0]), (gap[1], hi)] if gap is not None else []
                for a, b in pieces:
                    if b - a > 1e-6:
                        rects.append((line - t / 2, a, line + t / 2, b) if di else (a, line - t / 2, b, line + t / 2))
    return np.array(rects, np.float64)


# --- families ----------------------------------------------------------------------------------------
def _rooms(rng):
    nx, ny = int(rng.integers(3, 5)), int(rng.integers(3, 5))
    widths, heights = rng.uniform(4.0, 7.0, nx), rng.uniform(4.0, 7.0, ny)
    corridor_col = int(rng.integers(nx)) if rng.random() < 0.7 else -1
    corridor_row = int(rng.integers(ny)) if rng.random() < 0.5 else -1
    if corridor_col >= 0:
        widths[corridor_col] = rng.uniform(2.0, 2.6)
    if corridor_row >= 0:
        heights[corridor_row] = rng.uniform(2.0, 2.6)
    xs, ys = np.concatenate([[0.0], np.cumsum(widths)]), np.concatenate([[0.0], np.cumsum(heights)])
    open_edges = _spanning_edges(rng, nx, ny, extra_fraction=0.35)
    # Corridors are open along their length; elsewhere passages are doorways of 1.2-1.8 m.
    for i in range(nx - 1):
        for j in range(ny):
            if j == corridor_row:
                open_edges.add(((i, j), (i + 1, j)))
    for i in range(nx):
        for j in range(ny - 1):
            if i == corridor_col:
                open_edges.add(((i, j), (i, j + 1)))
    doors = {}
    for edge in sorted(open_edges):
        (i, j), (k, _) = edge
        lo, hi = (ys[j], ys[j + 1]) if k != i else (xs[i], xs[i + 1])
        in_corridor = (k != i and j == corridor_row) or (k == i and i == corridor_col)
        if in_corridor or rng.random() < 0.15:
            doors[edge] = (lo + WALL_THICKNESS / 2, hi - WALL_THICKNESS / 2)  # fully open
        else:
            width = rng.uniform(1.2, 1.8)
            start = rng.uniform(lo + 0.5, hi - 0.5 - width)
            doors[edge] = (start, start + width)
    solids = _grid_walls(xs, ys, open_edges, doors.get)
    side_colours = _distinct_colours(rng, 4, (nx, ny))   # each room: 4 differently coloured walls

    def colour_fn(points, normals):
        i = np.clip(np.searchsorted(xs, points[:, 0]) - 1, 0, nx - 1)
        j = np.clip(np.searchsorted(ys, points[:, 1]) - 1, 0, ny - 1)
        # A face seen from inside a wall's band is a door frame.
        near_x = np.abs(points[:, 0, None] - xs[1:-1]).min(-1, initial=np.inf) < WALL_THICKNESS / 2
        near_y = np.abs(points[:, 1, None] - ys[1:-1]).min(-1, initial=np.inf) < WALL_THICKNESS / 2
        return np.where(near_x | near_y, DOOR_FRAME, side_colours[i, j, _side_index(normals)])

    cylinders, cyl_colours = [], []
    for i in range(nx):
        for j in range(ny):
            if widths[i] < 3.5 or heights[j] < 3.5 or rng.random() > 0.5:
                continue
            r = rng.uniform(0.3, 0.5)
            margin = 1.4 + r
            cylinders.append((rng.uniform(xs[i] + margin, xs[i + 1] - margin),
                              rng.uniform(ys[j] + margin, ys[j + 1] - margin), r))
            cyl_colours.append(rng.choice(WALL_COLOURS, 2, replace=False))
    return solids, (xs, ys), colour_fn, np.array(cylinders).reshape(-1, 3), np.array(cyl_colours).reshape(-1, 2)


def _maze(rng, cell=2.0):
    nx, ny = int(rng.integers(6, 9)), int(rng.integers(6, 9))
    xs, ys = np.arange(nx + 1) * cell, np.arange(ny + 1) * cell
    open_edges = _spanning_edges(rng, nx, ny, extra_fraction=0.15)  # braided: some loops
    t = WALL_THICKNESS
    solids = _grid_walls(xs, ys, open_edges, lambda edge: None, t)  # open edge: no wall at all
    side_colours = rng.choice(WALL_COLOURS, (nx, ny, 4))

    def colour_fn(points, normals):
        i = np.clip((points[:, 0] // cell).astype(int), 0, nx - 1)
        j = np.clip((points[:, 1] // cell).astype(int), 0, ny - 1)
        return side_colours[i, j, _side_index(normals)]

    return solids, (xs, ys), colour_fn, np.zeros((0, 3)), np.zeros((0, 2), np.int64)


def _yard(rng, chunk=4.0):
    w, h = rng.uniform(16.0, 24.0), rng.uniform(16.0, 24.0)
    t = 0.3
    solids = [(-t, -t, w + t, 0.0), (-t, h, w + t, h + t), (-t, 0.0, 0.0, h), (w, 0.0, w + t, h)]
    solid_colours = [-1, -1, -1, -1]      # boundary: coloured by chunk along the wall
    circles = []                          # (x, y, keep-out radius) of everything placed so far

    def place(radius, margin=1.6):
        for _ in range(200):
            c = rng.uniform((radius + margin, radius + margin), (w - radius - margin, h - radius - margin))
            if all(np.hypot(*(c - (x, y))) > radius + r + margin for x, y, r in circles):
                circles.append((*c, radius))
                return c
        return None

    for _ in range(int(rng.integers(2, 4))):          # free-standing walls 3-6 m
        length, horizontal = rng.uniform(3.0, 6.0), rng.random() < 0.5
        c = place(length / 2)
        if c is not None:
            dx, dy = (length / 2, t / 2) if horizontal else (t / 2, length / 2)
            solids.append((c[0] - dx, c[1] - dy, c[0] + dx, c[1] + dy))
            solid_colours.append(-2)                    # coloured per side
    cylinders = []
    for _ in range(int(rng.integers(6, 11))):         # pillars
        r = rng.uniform(0.25, 0.7)
        c = place(r)
        if c is not None:
            cylinders.append((c[0], c[1], r))
    for _ in range(int(rng.integers(3, 6))):          # landmark boxes 0.8-2 m
        half = rng.uniform(0.4, 1.0, 2)
        c = place(float(np.hypot(*half)))
        if c is not None:
            solids.append((c[0] - half[0], c[1] - half[1], c[0] + half[0], c[1] + half[1]))
            solid_colours.append(int(rng.choice(WALL_COLOURS)))
    cyl_colours = np.array([rng.choice(WALL_COLOURS, 2, replace=False) for _ in cylinders]).reshape(-1, 2)
    solids = np.array(solids, np.float64)
    solid_colours = np.array(solid_colours)
    n_chunks = int(np.ceil(max(w, h) / chunk))
    boundary_colours = rng.choice(WALL_COLOURS, (4, n_chunks))
    wall_side_colours = rng.choice(WALL_COLOURS, (len(solids), 4))
    lines = (np.arange(0.0, w, chunk), np.arange(0.0, h, chunk))

    def colour_fn(points, normals):
        inner = points - normals * 2e-3                 # a point just inside the solid
        side = _side_index(normals)
        # Which solid the face belongs to: boundary walls come first and hold points outside [0,w]x[0,h].
        s = solids
        hit = ((inner[:, 0, None] >= s[:, 0]) & (inner[:, 0, None] <= s[:, 2])
               & (inner[:, 1, None] >= s[:, 1]) & (inner[:, 1, None] <= s[:, 3]))
        k = np.argmax(hit[:, ::-1], 1)
        k = len(s) - 1 - k                              # the latest placed solid containing the point
        along = np.where(np.abs(normals[:, 0]) > 0.5, points[:, 1], points[:, 0])
        boundary = boundary_colours[side, np.clip((along // chunk).astype(int), 0, n_chunks - 1)]
        kind = solid_colours[k]
        return np.select([kind == -1, kind == -2], [boundary, wall_side_colours[k, side]], kind)

    return solids, lines, colour_fn, np.array(cylinders).reshape(-1, 3), cyl_colours


_GENERATORS = {"rooms": _rooms, "yard": _yard, "maze": _maze}
