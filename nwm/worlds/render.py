"""Batched column raycaster (2.5D) for the embedded world: exact, stateless and deterministic at float poses.

Camera (``Camera``, defaults): a pinhole looking along the pose's yaw, level (no pitch or roll),
horizontal field of view ``FOV_DEG`` = 90 deg, square pixels (so a 64x64 image also spans 90 deg
vertically), focal length f = (W / 2) / tan(fov / 2) pixels (32 px at 64 wide), eye ``EYE_HEIGHT`` =
0.5 m above the floor, horizon on the image's middle row boundary. Walls and pillars are
``WALL_HEIGHT`` = 2.0 m tall and stand on the floor; above them is the sky.

Pixel (row i, column j) of an H x W image has camera-frame offsets x = (j + 0.5 - W/2) / f to the
right and y = (i + 0.5 - H/2) / f downwards. A surface at depth d (along the optical axis) and height
h [m] appears at y = (eye - h) / d, so a wall at depth d spans rows whose centres lie between
f (eye - WALL_HEIGHT) / d and f eye / d below the horizon. ``cast_columns`` returns that depth.

Look (chosen for a small model at 64x64, see maps.py): wall faces in flat palette colours with 1 m
light/dark panels and a dark 0.2 m skirting, shaded by their orientation to a fixed sun; pillars
two-coloured (lower/upper half) and shaded round; the floor a low-contrast 1 m checker that fades
with distance (it would alias near the horizon); the sky a vertical gradient with a warm glow towards
the sun's azimuth (a compass cue); everything fades into the horizon colour with distance.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from nwm.worlds.maps import WorldMap

FOV_DEG = 90.0
EYE_HEIGHT = 0.5
WALL_HEIGHT = 2.0
IMAGE_SIZE = 64
# The anti-aliasing the embedded datasets are rendered with: every frame made for a model trained on them
# (context, goal, truth) uses it too, so that the model sees frames filtered as in training.
DATASET_SUPERSAMPLE = 2

PANEL_WIDTH = 1.0        # m: light/dark panels along a wall face
PANEL_DARK = 0.78        # brightness of every other panel
SKIRTING_HEIGHT = 0.2    # m
SKIRTING_DARK = 0.45
TILE_SIZE = 1.0          # m: floor checker
TILE_CONTRAST = 0.12
TILE_FADE = 3.0          # m: checker contrast e-folding depth
FOG_DISTANCE = 30.0      # m: e-folding distance of the fade into the horizon colour
SUN_AZIMUTH = math.radians(40.0)
HORIZON_RGB = np.array((205, 215, 225), np.float32)
ZENITH_RGB = np.array((70, 120, 200), np.float32)
SUN_GLOW_RGB = np.array((50, 30, -20), np.float32)    # added to the sky towards the sun (R stays <= 255)
_HIT_EPS = 1e-3          # m: faces are extended by this much so rays cannot slip through joints


@dataclass(frozen=True)
class Camera:
    """The pinhole camera of a rendered frame: ``width`` x ``height`` pixels, horizontal field of
    view ``fov_deg``, eye height ``eye_height`` [m] above the floor, level and looking along yaw."""

    width: int = IMAGE_SIZE
    height: int = IMAGE_SIZE
    fov_deg: float = FOV_DEG
    eye_height: float = EYE_HEIGHT

    @classmethod
    def of(cls, size=IMAGE_SIZE, fov_deg: float = FOV_DEG, eye_height: float = EYE_HEIGHT) -> "Camera":
        """A camera from an image ``size`` (int for square or (H, W))."""
        h, w = (size, size) if np.isscalar(size) else size
        if int(h) < 1 or int(w) < 1:
            raise ValueError(f"image size must be positive, got {size}")
        if not 0 < fov_deg < 180:
            raise ValueError(f"horizontal field of view must be in (0, 180) degrees, got {fov_deg}")
        return cls(int(w), int(h), float(fov_deg), float(eye_height))

    @property
    def focal_px(self) -> float:
        return self.width / 2 / math.tan(math.radians(self.fov_deg) / 2)

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2 * math.atan(self.height / 2 / self.focal_px))

    def scaled(self, factor: int) -> "Camera":
        return Camera(self.width * factor, self.height * factor, self.fov_deg, self.eye_height)

    def to_dict(self) -> dict:
        return {**asdict(self), "vfov_deg": self.vfov_deg, "focal_px": self.focal_px,
                "wall_height": WALL_HEIGHT}


@dataclass
class ColumnHits:
    """What the ray through each image column meets first: ``depth`` (B, W) along the optical axis
    [m] (inf for nothing), ``is_cylinder`` (B, W), ``index`` (B, W) of the segment or cylinder (-1 for
    nothing), ``along`` (B, W) metres from the segment's start, or the angle [rad] around the pillar."""

    depth: np.ndarray
    is_cylinder: np.ndarray
    index: np.ndarray
    along: np.ndarray


def _column_rays(poses: np.ndarray, camera: Camera):
    """Ray directions (B, W) x2, scaled so that their forward component is 1 (t = depth)."""
    u = ((np.arange(camera.width, dtype=np.float32) + 0.5 - camera.width / 2) / camera.focal_px)
    c, s = np.cos(poses[:, 2:3]).astype(np.float32), np.sin(poses[:, 2:3]).astype(np.float32)
    return c + u * s, s - u * c, u   # forward (c, s) plus u times right (s, -c)


def cast_columns(world_map: WorldMap, poses, camera: Camera) -> ColumnHits:
    """Intersect every column's ray with every wall face and pillar (vectorised over B x W x S)."""
    poses = np.asarray(poses, np.float64).reshape(-1, 3)
    b, w = len(poses), camera.width
    rx, ry, _ = _column_rays(poses, camera)
    px, py = poses[:, 0:1].astype(np.float32), poses[:, 1:2].astype(np.float32)
    depth = np.full((b, w), np.inf, np.float32)
    index = np.full((b, w), -1, np.int64)
    along = np.zeros((b, w), np.float32)
    is_cyl = np.zeros((b, w), bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        seg = world_map.segments.astype(np.float32)
        if len(seg):
            ex, ey = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
            length = np.sqrt(ex * ex + ey * ey)
            s_eps = _HIT_EPS / length
            apx, apy = seg[:, 0] - px, seg[:, 1] - py                 # (B, S)
            denom = rx[:, :, None] * ey - ry[:, :, None] * ex          # (B, W, S)
            t = (apx * ey - apy * ex)[:, None, :] / denom
            s = (apx[:, None, :] * ry[:, :, None] - apy[:, None, :] * rx[:, :, None]) / denom
            t = np.where((t > 1e-4) & (s >= -s_eps) & (s <= 1 + s_eps), t, np.inf)
            k = np.argmin(t, -1)
            depth = np.take_along_axis(t, k[..., None], -1)[..., 0]
            hit = np.isfinite(depth)
            index = np.where(hit, k, -1)
            along = np.where(hit, np.take_along_axis(s, k[..., None], -1)[..., 0] * length[k], 0)
        cyl = world_map.cylinders.astype(np.float32)
        if len(cyl):
            ocx, ocy = px - cyl[:, 0], py - cyl[:, 1]                  # (B, C)
            bb = rx[:, :, None] * ocx[:, None, :] + ry[:, :, None] * ocy[:, None, :]
            aa = (rx * rx + ry * ry)[:, :, None]
            cc = (ocx * ocx + ocy * ocy - cyl[:, 2] ** 2)[:, None, :]
            tc = (-bb - np.sqrt(bb * bb - aa * cc)) / aa
            tc = np.where(tc > 1e-4, tc, np.inf)                       # nan (a miss) compares False
            kc = np.argmin(tc, -1)
            dc = np.take_along_axis(tc, kc[..., None], -1)[..., 0]
            is_cyl = dc < depth
            hx, hy = px + dc * rx - cyl[kc, 0], py + dc * ry - cyl[kc, 1]
            depth = np.where(is_cyl, dc, depth)
            index = np.where(is_cyl, kc, index)
            along = np.where(is_cyl, np.arctan2(hy, hx), along)
    return ColumnHits(depth, is_cyl, index, along)


def _column_colours(world_map: WorldMap, hits: ColumnHits):
    """Per column: the colour below and above a split height, and that height [m]."""
    seg_rgb = world_map.segment_rgb().astype(np.float32)
    seg = world_map.segments
    normal = np.stack([-(seg[:, 3] - seg[:, 1]), seg[:, 2] - seg[:, 0]], -1)
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    sun = np.array([math.cos(SUN_AZIMUTH), math.sin(SUN_AZIMUTH)])
    seg_shade = (0.72 + 0.28 * np.abs(normal @ sun)).astype(np.float32)   # walls are two-sided
    k = np.maximum(hits.index, 0)    # columns that hit nothing are masked out later
    wall_rgb = np.zeros(hits.depth.shape + (3,), np.float32)
    if len(seg):
        ks = np.minimum(k, len(seg) - 1)  # cylinder columns may carry larger indices
        panel = np.where(np.floor(hits.along / PANEL_WIDTH) % 2 == 1, PANEL_DARK, 1.0).astype(np.float32)
        wall_rgb = seg_rgb[ks] * (seg_shade[ks] * panel)[..., None]
    lower, upper = wall_rgb * SKIRTING_DARK, wall_rgb
    split = np.full(hits.depth.shape, SKIRTING_HEIGHT, np.float32)
    if len(world_map.cylinders):
        cyl_rgb = world_map.cylinder_rgb().astype(np.float32)
        kc = np.minimum(k, len(cyl_rgb) - 1)
        shade = (0.6 + 0.4 * (0.5 + 0.5 * np.cos(hits.along - SUN_AZIMUTH))).astype(np.float32)[..., None]
        m = hits.is_cylinder[..., None]
        lower = np.where(m, cyl_rgb[kc, 0] * shade, lower)
        upper = np.where(m, cyl_rgb[kc, 1] * shade, upper)
        split = np.where(hits.is_cylinder, WALL_HEIGHT / 2, split)
    fog = np.exp(-np.minimum(hits.depth, 1e6) / FOG_DISTANCE)[..., None]
    lower = lower * fog + HORIZON_RGB * (1 - fog)
    upper = upper * fog + HORIZON_RGB * (1 - fog)
    return lower, upper, split


def _background(world_map: WorldMap, poses: np.ndarray, camera: Camera) -> np.ndarray:
    """Sky above the horizon and floor below it, per pixel: uint8 (B, H, W, 3).

    Every colour here lies in [0, 255] by construction (the constants above), so no clipping."""
    f = camera.focal_px
    y = (np.arange(camera.height, dtype=np.float32) + 0.5 - camera.height / 2) / f
    n_sky = int(np.count_nonzero(y <= 0))     # rows are ordered top to bottom: sky first
    rx, ry, u = _column_rays(poses, camera)
    out = np.empty((len(poses), camera.height, camera.width, 3), np.uint8)
    # Sky: gradient by elevation, plus a glow towards the sun's azimuth.
    weight = ((np.arctan(-y[:n_sky]) / (math.pi / 2)) ** 0.7)[:, None]
    base = HORIZON_RGB * (1 - weight) + ZENITH_RGB * weight + 0.5              # +0.5: round on cast
    glow_rows = SUN_GLOW_RGB * (1 - weight)
    azimuth = poses[:, 2:3].astype(np.float32) - np.arctan(u)
    glow = np.maximum(np.cos(azimuth - SUN_AZIMUTH), 0) ** 3
    out[:, :n_sky] = base[None, :, None] + glow[:, None, :, None] * glow_rows[None, :, None]
    # Floor: the ray of row y meets the floor at depth eye / y; two tile tones per row.
    z = camera.eye_height / y[n_sky:]
    fx = poses[:, 0:1, None].astype(np.float32) + z[None, :, None] * rx[:, None, :]
    fy = poses[:, 1:2, None].astype(np.float32) + z[None, :, None] * ry[:, None, :]
    odd = ((np.floor(fx / TILE_SIZE) + np.floor(fy / TILE_SIZE)).astype(np.int64) & 1).astype(bool)
    fog = np.exp(-z / FOG_DISTANCE)[:, None]
    contrast = (TILE_CONTRAST * np.exp(-z / TILE_FADE))[:, None]
    floor_rgb = np.array(world_map.floor_rgb, np.float32)
    tones = [(floor_rgb * (1 + sign * contrast) * fog + HORIZON_RGB * (1 - fog) + 0.5).astype(np.uint8)
             for sign in (-1, 1)]
    out[:, n_sky:] = np.where(odd[..., None], tones[1][None, :, None], tones[0][None, :, None])
    return out


def _render_fine(world_map: WorldMap, poses: np.ndarray, camera: Camera) -> np.ndarray:
    """uint8 (B, H, W, 3) frames at the camera's own resolution."""
    hits = cast_columns(world_map, poses, camera)
    lower, upper, split = _column_colours(world_map, hits)
    image = _background(world_map, poses, camera)
    y = ((np.arange(camera.height, dtype=np.float32) + 0.5 - camera.height / 2)
         / camera.focal_px)[None, :, None]
    # A surface at depth d shows height h at image offset y = (eye - h) / d.
    depth = np.minimum(hits.depth, 1e6)
    y_bottom = (camera.eye_height / depth)[:, None, :]
    y_split = ((camera.eye_height - split) / depth)[:, None, :]
    y_top = ((camera.eye_height - WALL_HEIGHT) / depth)[:, None, :]
    for colour, mask in ((lower, (y > y_split) & (y <= y_bottom)), (upper, (y >= y_top) & (y <= y_split))):
        np.copyto(image, (colour + 0.5).astype(np.uint8)[:, None], where=mask[..., None])
    return image


def _downsample(image: np.ndarray, factor: int) -> np.ndarray:
    """Average ``factor`` x ``factor`` pixel blocks of uint8 (B, H, W, 3), rounding half up."""
    total = np.zeros((image.shape[0], image.shape[1] // factor, image.shape[2] // factor, 3), np.uint16)
    for i in range(factor):
        for j in range(factor):
            total += image[:, i::factor, j::factor]
    return ((total + factor * factor // 2) // (factor * factor)).astype(np.uint8)


def render(world_map: WorldMap, poses, size=IMAGE_SIZE, fov_deg: float = FOV_DEG,
           eye_height: float = EYE_HEIGHT, supersample: int = 1, max_batch: int = 64) -> np.ndarray:
    """Frames seen from ``poses`` (B, 3) = (x, y, yaw) [m, rad]: uint8 (B, H, W, 3) RGB.

    ``size`` is an int (square) or (H, W); ``fov_deg`` the horizontal field of view (default 90);
    ``eye_height`` [m] (default 0.5); walls are ``WALL_HEIGHT`` = 2 m. ``supersample`` = s renders at
    s x the resolution and averages s x s blocks (anti-aliasing). The result depends only on each
    pose (a batch equals its frames rendered one by one); ``max_batch`` only bounds memory.
    """
    if int(supersample) < 1:
        raise ValueError(f"supersample must be a positive integer, got {supersample}")
    s = int(supersample)
    camera = Camera.of(size, fov_deg, eye_height)
    poses = np.asarray(poses, np.float64).reshape(-1, 3)
    if not np.isfinite(poses).all():
        raise ValueError("poses must be finite (x, y, yaw) triples")
    fine = camera.scaled(s)
    out = np.empty((len(poses), camera.height, camera.width, 3), np.uint8)
    for start in range(0, len(poses), max_batch):
        image = _render_fine(world_map, poses[start:start + max_batch], fine)
        out[start:start + max_batch] = _downsample(image, s) if s > 1 else image
    return out


def render_depth(world_map: WorldMap, poses, width: int = IMAGE_SIZE, fov_deg: float = FOV_DEG) -> np.ndarray:
    """(B, width) depth [m] along the optical axis of the first surface in each column (inf: none)."""
    camera = Camera.of((1, width), fov_deg)
    return cast_columns(world_map, np.asarray(poses, np.float64).reshape(-1, 3), camera).depth
