"""A dataset from a renderer no one here wrote: Bullet's TinyRenderer (the ``pybullet`` package), laid out as the
official NWM/NoMaD repositories lay theirs out, so that issue 25's proof runs on frames the embedded raycaster
never drew:

    <out>/datasets/bullet/<traj>/{0.jpg, ..., traj_data.pkl}   160x120 frames, 4 Hz, position (T, 2), yaw (T,)
    <out>/data_splits/bullet/{train,test}/traj_names.txt         whole maps held out for test
    <out>/config/data_config.yaml                                top-level action_stats, a section per dataset

Each map is a walled arena on a tiled floor, with boxes, cylinders and, in half the maps, an inner wall with
a doorway; walls and objects get random colours and a stripe texture. A differential-drive robot wanders
through it at about ``SPACING`` metres a frame, turning toward open space when something is close ahead. The
camera sits ``EYE_HEIGHT`` above the floor with a 90-degree horizontal field of view, as in the embedded world.

    python tools/bullet_world.py --out data/bullet            # 20 train maps + 6 test maps, ~3 min
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pybullet
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from nwm.data.trajectory_folder import write_traj_names, write_trajectory  # noqa: E402

NAME = "bullet"
SPACING = 0.25          # metres a frame at the median speed: the data config's metric_waypoint_spacing
EYE_HEIGHT = 0.5
ROBOT_RADIUS = 0.3
WIDTH, HEIGHT = 160, 120
HFOV_DEG = 90.0
# The official config's shared action_stats and two of its dataset sections, beside this dataset's own.
DATA_CONFIG = {"action_stats": {"min": [-2.5, -4], "max": [5, 4]},
               "recon": {"metric_waypoint_spacing": 0.25}, "scand": {"metric_waypoint_spacing": 0.38},
               NAME: {"metric_waypoint_spacing": SPACING}}


@dataclass
class Obstacles:
    """The map's footprint for collision checks: axis-aligned boxes (x0, y0, x1, y1) and circles (x, y, r)."""
    boxes: list[tuple[float, float, float, float]] = field(default_factory=list)
    circles: list[tuple[float, float, float]] = field(default_factory=list)

    def clearance(self, x: float, y: float) -> float:
        """Distance from (x, y) to the nearest obstacle's edge (negative inside one)."""
        best = math.inf
        for x0, y0, x1, y1 in self.boxes:
            dx, dy = max(x0 - x, 0.0, x - x1), max(y0 - y, 0.0, y - y1)
            inside = dx == 0 and dy == 0
            best = min(best, -min(x - x0, x1 - x, y - y0, y1 - y) if inside else math.hypot(dx, dy))
        for cx, cy, r in self.circles:
            best = min(best, math.hypot(x - cx, y - cy) - r)
        return best


def stripe_texture(rng: np.random.Generator, folder: Path, index: int) -> int:
    """A random two-colour stripe or checker texture (stretched over a box face), loaded into Bullet; returns its
    id."""
    a, b = rng.uniform(40, 230, 3), rng.uniform(40, 230, 3)
    size, period = 64, int(rng.integers(4, 17))
    u = np.arange(size)[None, :] // period
    v = np.arange(size)[:, None] // period
    mask = (u + v) % 2 if rng.random() < 0.5 else np.broadcast_to(u % 2, (size, size))
    image = np.where(mask[..., None] == 1, a, b).astype(np.uint8)
    path = folder / f"texture_{index}.png"
    cv2.imwrite(str(path), image)
    return pybullet.loadTexture(str(path))


def add_box(client: int, center, half, rgba, texture: int | None = None) -> None:
    visual = pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=client)
    body = pybullet.createMultiBody(0, -1, visual, basePosition=center, physicsClientId=client)
    if texture is not None:
        pybullet.changeVisualShape(body, -1, textureUniqueId=texture, physicsClientId=client)


def build_map(client: int, rng: np.random.Generator, textures: list[int], size: float) -> Obstacles:
    """A tiled floor, four walls, an optional inner wall with a doorway, and 6-12 objects; returns their footprint."""
    obstacles = Obstacles()
    # the floor: 1 m tiles in two colours, so that motion shows on it (a texture stretches over a whole face)
    tile_colors = [[*rng.uniform(0.2, 0.9, 3), 1] for _ in range(2)]
    tiles = [pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=[0.5, 0.5, 0.01], rgbaColor=color,
                                        physicsClientId=client) for color in tile_colors]
    for i in range(int(math.ceil(size))):
        for j in range(int(math.ceil(size))):
            pybullet.createMultiBody(0, -1, tiles[(i + j) % 2], basePosition=[i + 0.5, j + 0.5, -0.01],
                                     physicsClientId=client)
    height, thick = 1.5, 0.1

    def wall(x0, y0, x1, y1):
        obstacles.boxes.append((x0, y0, x1, y1))
        color = [*rng.uniform(0.3, 1.0, 3), 1]
        add_box(client, [(x0 + x1) / 2, (y0 + y1) / 2, height / 2], [(x1 - x0) / 2, (y1 - y0) / 2, height / 2],
                color, textures[int(rng.integers(len(textures)))] if rng.random() < 0.6 else None)

    wall(-thick, -thick, size + thick, 0)
    wall(-thick, size, size + thick, size + thick)
    wall(-thick, 0, 0, size)
    wall(size, 0, size + thick, size)
    if rng.random() < 0.5:                                  # an inner wall across x = mid, a 1.6 m doorway
        mid, door = size * rng.uniform(0.4, 0.6), rng.uniform(1.0, size - 2.6)
        wall(mid - thick / 2, 0, mid + thick / 2, door)
        wall(mid - thick / 2, door + 1.6, mid + thick / 2, size)
    for _ in range(int(rng.integers(6, 13))):
        x, y = rng.uniform(1.0, size - 1.0, 2)
        color = [*rng.uniform(0.1, 1.0, 3), 1]
        if rng.random() < 0.5:
            half = rng.uniform(0.15, 0.6, 2)
            tall = rng.uniform(0.3, 1.4)
            obstacles.boxes.append((x - half[0], y - half[1], x + half[0], y + half[1]))
            add_box(client, [x, y, tall / 2], [half[0], half[1], tall / 2], color,
                    textures[int(rng.integers(len(textures)))] if rng.random() < 0.5 else None)
        else:
            radius, tall = rng.uniform(0.15, 0.45), rng.uniform(0.4, 1.6)
            obstacles.circles.append((x, y, radius))
            visual = pybullet.createVisualShape(pybullet.GEOM_CYLINDER, radius=radius, length=tall,
                                                rgbaColor=color, physicsClientId=client)
            pybullet.createMultiBody(0, -1, visual, basePosition=[x, y, tall / 2], physicsClientId=client)
    return obstacles


def free_distance(obstacles: Obstacles, x: float, y: float, yaw: float, reach: float = 2.0) -> float:
    """How far the robot can drive along ``yaw`` before it comes within its radius of an obstacle."""
    for travelled in np.arange(0.1, reach + 1e-9, 0.1):
        if obstacles.clearance(x + travelled * math.cos(yaw), y + travelled * math.sin(yaw)) < ROBOT_RADIUS:
            return travelled - 0.1
    return reach


def drive(obstacles: Obstacles, rng: np.random.Generator, size: float, length: int) -> np.ndarray:
    """(length, 3) poses of a wandering robot: a smooth random turn rate, steering to open space near walls."""
    while True:
        x, y = rng.uniform(0.6, size - 0.6, 2)
        if obstacles.clearance(x, y) > ROBOT_RADIUS + 0.2:
            break
    yaw, turn = rng.uniform(-math.pi, math.pi), 0.0
    poses = []
    for _ in range(length):
        poses.append((x, y, yaw))
        turn = float(np.clip(0.8 * turn + rng.normal(0, 0.08), -0.35, 0.35))
        if free_distance(obstacles, x, y, yaw + turn) < 1.0:
            options = yaw + np.linspace(-0.6, 0.6, 13)
            best = max(options, key=lambda heading: free_distance(obstacles, x, y, heading))
            turn = float(np.clip(best - yaw, -0.6, 0.6))
        yaw = math.atan2(math.sin(yaw + turn), math.cos(yaw + turn))
        step = SPACING * rng.uniform(0.8, 1.2)
        step = min(step, max(free_distance(obstacles, x, y, yaw, reach=step), 0.0))
        x, y = x + step * math.cos(yaw), y + step * math.sin(yaw)
    return np.array(poses)


def render(client: int, poses: np.ndarray) -> np.ndarray:
    """uint8 (T, HEIGHT, WIDTH, 3) RGB frames from the robot's camera at each pose."""
    vfov = math.degrees(2 * math.atan(math.tan(math.radians(HFOV_DEG / 2)) * HEIGHT / WIDTH))
    projection = pybullet.computeProjectionMatrixFOV(vfov, WIDTH / HEIGHT, 0.05, 40.0, physicsClientId=client)
    frames = []
    for x, y, yaw in poses:
        eye = [x, y, EYE_HEIGHT]
        target = [x + math.cos(yaw), y + math.sin(yaw), EYE_HEIGHT]
        view = pybullet.computeViewMatrix(eye, target, [0, 0, 1], physicsClientId=client)
        _, _, rgba, _, _ = pybullet.getCameraImage(WIDTH, HEIGHT, view, projection, shadow=1,
                                                   lightDirection=[2, 1, 4], renderer=pybullet.ER_TINY_RENDERER,
                                                   physicsClientId=client)
        frames.append(np.asarray(rgba, np.uint8).reshape(HEIGHT, WIDTH, 4)[..., :3])
    return np.stack(frames)


def make_map(out: Path, map_name: str, seed: int, trajectories: int, length: int) -> list[str]:
    """Build one map in a fresh Bullet client, drive and render its trajectories; returns their names."""
    rng = np.random.default_rng(seed)
    client = pybullet.connect(pybullet.DIRECT)
    try:
        with tempfile.TemporaryDirectory() as folder:
            textures = [stripe_texture(rng, Path(folder), i) for i in range(3)]
            size = float(rng.uniform(7.0, 11.0))
            obstacles = build_map(client, rng, textures, size)
            names = []
            for t in range(trajectories):
                poses = drive(obstacles, rng, size, length)
                name = f"{map_name}_t{t:03d}"
                write_trajectory(out / "datasets" / NAME, name, render(client, poses), poses)
                names.append(name)
    finally:
        pybullet.disconnect(client)
    return names


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--train-maps", type=int, default=20)
    parser.add_argument("--test-maps", type=int, default=6)
    parser.add_argument("--trajectories", type=int, default=12, help="per map")
    parser.add_argument("--length", type=int, default=80, help="frames per trajectory (4 Hz)")
    parser.add_argument("--seed", type=int, default=0, help="the dataset seed: another one makes another world")
    args = parser.parse_args(argv)
    splits = {}
    for split, count, offset in (("train", args.train_maps, 0), ("test", args.test_maps, 1_000_000)):
        names = []
        for m in range(count):
            map_seed = args.seed * 10_000_000 + offset + m
            names += make_map(args.out, f"{split}_{map_seed:08d}", map_seed, args.trajectories, args.length)
            print(f"{split} map {m + 1}/{count}: {len(names)} trajectories", flush=True)
        splits[split] = names
    for split, names in splits.items():
        (args.out / "data_splits" / NAME / split).mkdir(parents=True, exist_ok=True)
        write_traj_names(args.out / "data_splits" / NAME / split, names)
    (args.out / "config").mkdir(parents=True, exist_ok=True)
    (args.out / "config" / "data_config.yaml").write_text(yaml.safe_dump(DATA_CONFIG, sort_keys=False))


if __name__ == "__main__":
    main()
