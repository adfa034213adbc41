"""A tiny dataset in the official repository's layout, as a user's robot logs look after NoMaD's scripts:

    <base>/datasets/mybot/<traj>/{0.jpg, ..., traj_data.pkl}   4:3 frames, yaw (T, 1) as NoMaD writes it
    <base>/config/data_config.yaml                              top-level action_stats, a section per dataset
    <base>/data_splits/mybot/{train,test}/traj_names.txt
"""
import math
import pickle
from pathlib import Path

import numpy as np
import yaml

from nwm.data.trajectory_folder import write_traj_names, write_trajectory

NAME = "mybot"
SPACING = 0.2       # the config's metric_waypoint_spacing; the robot moves exactly this far per frame
OFFICIAL_CONFIG = {"action_stats": {"min": [-2.5, -4], "max": [5, 4]},
                   "recon": {"metric_waypoint_spacing": 0.25}, "scand": {"metric_waypoint_spacing": 0.38},
                   NAME: {"metric_waypoint_spacing": SPACING}}


def arc(length: int, turn: float, start_yaw: float = 0.3) -> np.ndarray:
    """(T, 3) poses of a robot driving forward SPACING per frame while turning ``turn`` radians per frame."""
    yaw = start_yaw + turn * np.arange(length)
    xy = np.cumsum(SPACING * np.stack([np.cos(yaw), np.sin(yaw)], 1), 0) - SPACING * np.array([[1.0, 0.0]])
    return np.concatenate([xy, yaw[:, None]], 1)


def frames_of(poses: np.ndarray, width: int = 40, height: int = 30) -> np.ndarray:
    """uint8 (T, H, W, 3) frames whose colours follow the pose, so the models have something to learn."""
    u = np.linspace(0, 1, width)[None, :, None]
    v = np.linspace(0, 1, height)[:, None, None]
    frames = [np.broadcast_to(128 + 100 * np.sin(np.array([3, 5, 7]) * u + 2 * v + x + 3 * math.sin(yaw)),
                              (height, width, 3)) for x, _, yaw in poses]
    return np.stack(frames).clip(0, 255).astype(np.uint8)


def write_official_dataset(base, n_trajectories: int = 6, length: int = 24, test: int = 2) -> Path:
    """Write the layout of the module docstring under ``base``; returns ``base``."""
    base = Path(base)
    names = [f"{NAME}_run{i:02d}" for i in range(n_trajectories)]
    for i, name in enumerate(names):
        poses = arc(length, turn=0.05 * (i - n_trajectories / 2))
        write_trajectory(base / "datasets" / NAME, name, frames_of(poses), poses)
        data = {"position": poses[:, :2], "yaw": poses[:, 2:3]}
        (base / "datasets" / NAME / name / "traj_data.pkl").write_bytes(pickle.dumps(data))
    (base / "config").mkdir(parents=True, exist_ok=True)
    (base / "config" / "data_config.yaml").write_text(yaml.safe_dump(OFFICIAL_CONFIG, sort_keys=False))
    splits = base / "data_splits" / NAME
    for split, split_names in (("train", names[test:]), ("test", names[:test])):
        (splits / split).mkdir(parents=True, exist_ok=True)
        write_traj_names(splits / split, split_names)
    return base
