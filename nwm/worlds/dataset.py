"""Datasets of the embedded world in the exact NWM / NoMaD trajectory-folder format.

Layout of ``make_dataset(out_dir, ...)``::

    <out>/<traj>/0.jpg ... <T-1>.jpg, traj_data.pkl   frames and poses (nwm.data.trajectory_folder)
    <out>/splits/train/traj_names.txt                  trajectories of train-seed maps only
    <out>/splits/test/traj_names.txt                   trajectories of held-out-seed maps only
    <out>/data_config.yaml                             {"nwm_world": metric_waypoint_spacing 0.25,
                                                        action_stats, fps, camera, world, ...}
    <out>/maps/<map_name>.json                         each map (WorldMap.to_dict)
    <out>/trajectories.json                            {traj_name: map_name}

Names: a map is ``<family>_<seed:07d>`` and its trajectories are ``<map_name>_t<k:03d>``, so the
map is also the name's prefix; ``map_for_trajectory`` reads trajectories.json, the authority.
Map seeds: map i of a split with dataset ``seed`` s has seed split_start + 10_000 s + i (train
seeds from 0, held-out from 1_000_000, see maps.split_of), family ``families[i % len(families)]``.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from nwm.data.trajectory_folder import (DataConfigError, read_data_config, write_data_config, write_traj_names,
                                        write_trajectory)
from nwm.fileio import atomic_write_bytes
from nwm.worlds.explore import FPS, METRIC_WAYPOINT_SPACING, ROBOT_RADIUS, explore
from nwm.worlds.maps import FAMILIES, HELDOUT_SEEDS, TRAIN_SEEDS, WorldMap, make_map
from nwm.worlds.render import DATASET_SUPERSAMPLE, EYE_HEIGHT, FOV_DEG, WALL_HEIGHT, Camera, render

DATASET_NAME = "nwm_world"
SPLITS = {"train": TRAIN_SEEDS, "test": HELDOUT_SEEDS}   # dataset split -> map seed range
_SEEDS_PER_DATASET_SEED = 10_000


def split_maps(split: str, n_maps: int, seed: int, families=FAMILIES) -> list[tuple[str, int]]:
    """(family, map seed) of the ``n_maps`` maps of dataset ``split`` ('train' or 'test')."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose 'train' or 'test'")
    unknown = [f for f in families if f not in FAMILIES]
    if unknown or not families:
        raise ValueError(f"families must be a non-empty subset of {FAMILIES}, got {list(families)}")
    if not 0 <= n_maps <= _SEEDS_PER_DATASET_SEED:
        raise ValueError(f"n_maps must be in [0, {_SEEDS_PER_DATASET_SEED}], got {n_maps}")
    base = SPLITS[split].start + _SEEDS_PER_DATASET_SEED * seed
    if seed < 0 or base + n_maps > SPLITS[split].stop:
        raise ValueError(f"dataset seed {seed} is out of range for the {split} map seeds")
    return [(families[i % len(families)], base + i) for i in range(n_maps)]


def make_dataset(out_dir, families=FAMILIES, n_maps: int = 24, n_test_maps: int = 6,
                 trajectories_per_map: int = 20, steps: int = 100, image_size: int = 64,
                 seed: int = 0, split: str = "both", supersample: int = DATASET_SUPERSAMPLE,
                 progress: bool = True) -> dict:
    """Make a dataset under ``out_dir`` (see the module docstring); returns a summary dict.

    ``split``: 'train' writes ``n_maps`` train-seed maps, 'test' ``n_test_maps`` held-out-seed maps,
    'both' both. Each map gets ``trajectories_per_map`` trajectories of ``steps`` frames at 4 Hz,
    rendered at ``image_size`` with ``supersample`` x ``supersample`` anti-aliasing.
    """
    if split not in ("train", "test", "both"):
        raise ValueError(f"split must be 'train', 'test' or 'both', got {split!r}")
    if trajectories_per_map < 1 or steps < 2:
        raise ValueError("need at least one trajectory per map and at least two steps")
    out = Path(out_dir)
    families = tuple(families)
    plan = {name: split_maps(name, count, seed, families)
            for name, count in (("train", n_maps), ("test", n_test_maps)) if split in (name, "both")}
    camera = Camera.of(image_size)
    traj_to_map, names = {}, {name: [] for name in plan}
    total = sum(len(maps) for maps in plan.values()) * trajectories_per_map
    with tqdm(total=total, unit="traj", desc="world dataset", disable=not progress) as bar:
        for split_name, maps in plan.items():
            for family, map_seed in maps:
                world_map = make_map(family, map_seed)
                world_map.save_json(out / "maps" / f"{world_map.name}.json")
                rng = np.random.default_rng([seed, map_seed, FAMILIES.index(family)])
                poses = explore(world_map, trajectories_per_map, steps, rng)
                frames = render(world_map, poses.reshape(-1, 3), image_size, supersample=supersample)
                frames = frames.reshape(trajectories_per_map, steps, *frames.shape[1:])
                for k in range(trajectories_per_map):
                    traj = f"{world_map.name}_t{k:03d}"
                    write_trajectory(out, traj, frames[k], poses[k])
                    traj_to_map[traj] = world_map.name
                    names[split_name].append(traj)
                    bar.update(1)
    for split_name, traj_names in names.items():
        write_traj_names(out / "splits" / split_name, traj_names)
    atomic_write_bytes(out / "trajectories.json", json.dumps(traj_to_map, indent=0).encode())
    # Square frames: the official 4:3 crop would cut them (nwm.data.datasets reads image_transform).
    write_data_config(out / "data_config.yaml", DATASET_NAME, METRIC_WAYPOINT_SPACING,
                      image_transform="resize", fps=FPS, camera=camera.to_dict(), supersample=int(supersample),
                      robot_radius=ROBOT_RADIUS, wall_height=WALL_HEIGHT,
                      families=list(families), steps_per_trajectory=int(steps),
                      maps={name: [f"{f}_{s:07d}" for f, s in maps] for name, maps in plan.items()})
    return {"out_dir": str(out), "trajectories": {k: len(v) for k, v in names.items()},
            "frames": len(traj_to_map) * steps, "maps": {k: len(v) for k, v in plan.items()}}


def oracle_render_settings(dataset_dir) -> dict:
    """How the oracle renders views of a world dataset, as its frames were made: the camera and anti-aliasing
    of its data_config (the embedded world's defaults where it names none); keyword arguments of ``render``."""
    try:
        config = read_data_config(Path(dataset_dir) / "data_config.yaml", DATASET_NAME)
    except (FileNotFoundError, DataConfigError):
        config = {}
    camera = config.get("camera") or {}
    return {"fov_deg": float(camera.get("fov_deg", FOV_DEG)), "eye_height": float(camera.get("eye_height", EYE_HEIGHT)),
            "supersample": int(config.get("supersample", DATASET_SUPERSAMPLE))}


def map_for_trajectory(dataset_dir, traj_name: str) -> WorldMap:
    """The map a trajectory of a world dataset was recorded in."""
    dataset_dir = Path(dataset_dir)
    index = dataset_dir / "trajectories.json"
    if not index.exists():
        raise FileNotFoundError(f"{dataset_dir} has no trajectories.json: is it a world dataset made by "
                                "nwm.worlds.make_dataset?")
    mapping = json.loads(index.read_text())
    if traj_name not in mapping:
        raise KeyError(f"trajectory {traj_name!r} is not in {index}")
    return WorldMap.load_json(dataset_dir / "maps" / f"{mapping[traj_name]}.json")


class DatasetTruth:
    """The truth of a world dataset at any pose: each trajectory's map (read once) rendered with the settings
    the dataset's frames were made with. What the evaluation's retrieval and the planners' oracle both draw."""

    def __init__(self, dataset_dir):
        self.root = Path(dataset_dir)
        self.render_settings = oracle_render_settings(self.root)
        self._maps: dict[str, WorldMap] = {}

    @staticmethod
    def available(dataset_dir) -> bool:
        """Whether the dataset names each trajectory's map (``trajectories.json``), so its truth can be drawn."""
        return (Path(dataset_dir) / "trajectories.json").is_file()

    def world_map(self, traj_name: str) -> WorldMap:
        if traj_name not in self._maps:
            self._maps[traj_name] = map_for_trajectory(self.root, traj_name)
        return self._maps[traj_name]

    def render(self, traj_name: str, poses, size: int) -> np.ndarray:
        """uint8 (M, size, size, 3) views of world poses (M, 3) in the trajectory's map."""
        return render(self.world_map(traj_name), np.asarray(poses).reshape(-1, 3), size=size, **self.render_settings)
