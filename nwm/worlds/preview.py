"""A contact sheet of a world dataset: per row, one map drawn from above with its trajectories, and
frames of one trajectory of that map (drawn with cv2; no matplotlib)."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from nwm.data.trajectory_folder import read_frame, read_poses, read_traj_names
from nwm.fileio import atomic_write_bytes
from nwm.worlds.maps import WorldMap

_TRAJ_COLOURS = [(255, 255, 255), (20, 20, 20), (255, 240, 120), (120, 255, 255), (255, 140, 255)]


def draw_map(world_map: WorldMap, size: int = 256, trajectories=(), marks=(), colours=None) -> np.ndarray:
    """uint8 (size, size, 3) RGB top-down plot: floor, coloured wall faces, pillars, trajectories
    ((T, 3) poses each, as polylines from a dot; ``colours``: one RGB each, default a fixed palette) and
    ``marks`` (poses drawn as small arrows); +y up."""
    xmin, ymin, xmax, ymax = world_map.bounds
    margin = 8
    scale = (size - 2 * margin) / max(xmax - xmin, ymax - ymin)

    def px(xy):
        xy = np.asarray(xy, np.float64)
        return np.stack([margin + (xy[..., 0] - xmin) * scale,
                         size - margin - (xy[..., 1] - ymin) * scale], -1).round().astype(np.int32)

    image = np.full((size, size, 3), 40, np.uint8)
    floor = tuple(int(c) for c in world_map.floor_rgb)
    cv2.rectangle(image, tuple(px((xmin, ymax))), tuple(px((xmax, ymin))), floor, -1)
    for x0, y0, x1, y1 in world_map.solids:
        cv2.rectangle(image, tuple(px((x0, y1))), tuple(px((x1, y0))), (60, 60, 60), -1)
    for seg, rgb in zip(world_map.segments, world_map.segment_rgb()):
        cv2.line(image, tuple(px(seg[:2])), tuple(px(seg[2:])), tuple(int(c) for c in rgb), 2)
    for (x, y, r), (lower, upper) in zip(world_map.cylinders, world_map.cylinder_rgb()):
        centre, radius = tuple(px((x, y))), max(2, int(round(r * scale)))
        cv2.circle(image, centre, radius, tuple(int(c) for c in lower), -1)
        cv2.circle(image, centre, radius, tuple(int(c) for c in upper), 2)
    for k, poses in enumerate(trajectories):
        colour = tuple(int(c) for c in colours[k]) if colours is not None else _TRAJ_COLOURS[k % len(_TRAJ_COLOURS)]
        points = px(np.asarray(poses)[:, :2])
        cv2.polylines(image, [points.reshape(-1, 1, 2)], False, colour, 1, cv2.LINE_AA)
        cv2.circle(image, tuple(points[0]), 3, colour, -1)
    for pose in marks:
        tip = (pose[0] + 0.8 * np.cos(pose[2]), pose[1] + 0.8 * np.sin(pose[2]))
        cv2.arrowedLine(image, tuple(px(pose[:2])), tuple(px(tip)), (255, 0, 0), 1, cv2.LINE_AA, tipLength=0.4)
    return image


def preview(dataset_dir, out_png, n_rows: int = 6, frames_per_row: int = 8, map_size: int = 256) -> Path:
    """Write a PNG contact sheet of a world dataset (train and test maps alternately) to ``out_png``."""
    root = Path(dataset_dir)
    traj_to_map = json.loads((root / "trajectories.json").read_text())
    by_split = {s: read_traj_names(root / "splits" / s) for s in ("train", "test")
                if (root / "splits" / s / "traj_names.txt").exists()}
    # One trajectory per map, alternating splits, so that held-out maps show too.
    picks, seen = [], set()
    queues = [list(v) for v in by_split.values()]
    while len(picks) < n_rows and any(queues):
        for queue in queues:
            while queue and traj_to_map[queue[0]] in seen:
                queue.pop(0)
            if queue and len(picks) < n_rows:
                picks.append(queue.pop(0))
                seen.add(traj_to_map[picks[-1]])
    if not picks:
        raise ValueError(f"{root} lists no trajectories in splits/train or splits/test")
    tile = map_size // 2
    per_line = (frames_per_row + 1) // 2
    rows = []
    for traj in picks:
        map_name = traj_to_map[traj]
        world_map = WorldMap.load_json(root / "maps" / f"{map_name}.json")
        same_map = [t for t, m in traj_to_map.items() if m == map_name][:5]
        poses = read_poses(root / traj)
        idx = np.linspace(0, len(poses) - 1, frames_per_row).round().astype(int)
        plot = draw_map(world_map, map_size, [read_poses(root / t) for t in same_map], poses[idx])
        split = next(s for s, names in by_split.items() if traj in names)
        cv2.putText(plot, f"{map_name} ({split})", (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1)
        frames = [cv2.resize(read_frame(root / traj, i), (tile, tile), interpolation=cv2.INTER_NEAREST)
                  for i in idx]
        frames += [np.zeros_like(frames[0])] * (2 * per_line - len(frames))
        strip = np.concatenate([np.concatenate(frames[:per_line], 1), np.concatenate(frames[per_line:], 1)], 0)
        rows.append(np.concatenate([plot, strip], 1))
    sheet = np.concatenate(rows, 0)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    if not ok:
        raise IOError("could not encode the preview PNG")
    atomic_write_bytes(Path(out_png), buf.tobytes())
    return Path(out_png)
