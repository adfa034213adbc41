"""Datasets as start points and replays (docs/explorer.md, What a person can do, item 1): NWM/NoMaD trajectory-folder datasets, named in
the server settings (``datasets: {name: folder}``); requests name them by id, never by path.

A dataset is opened once per image size as a :class:`nwm.data.datasets.TrajectorySplit` over all its
trajectories (frames are read lazily from the jpgs). Its splits come from ``splits/<split>/traj_names.txt``
(or, without a ``splits`` folder, every sub-folder holding a ``traj_data.pkl`` is one split, ``all``).
When the dataset carries its maps (a world dataset: ``trajectories.json`` + ``maps/``), the truth of a
pose is the oracle's render (``nwm.worlds.dataset.map_for_trajectory``); otherwise it is the nearest
recorded frame of the same trajectory, by pose.
"""
from __future__ import annotations

import re
import threading
from pathlib import Path

import numpy as np

from nwm.checkpoints import NAME_PATTERN
from nwm.data import actions as A
from server import responses as R
from server.schemas import TRAJ_PATTERN, DatasetRef
from server.errors import ExplorerError

NAME_RE = re.compile(NAME_PATTERN)
TRAJ_RE = re.compile(TRAJ_PATTERN)
YAW_WEIGHT_M_PER_RAD = 0.5   # nearest recorded frame: distance = |dxy| + 0.5 m per radian of |dyaw|
# A pose further than this many recorded steps (pose distance) from every recorded pose of its trajectory is off
# the recording's support: no frame was seen near it, so its "truth" says little (issue 39, a dataset with no map).
SUPPORT_RADIUS_STEPS = 2.0


class _Dataset:
    def __init__(self, name: str, spec):
        from nwm.data.datasets import waypoint_spacing
        from nwm.data.trajectory_folder import DataConfigError, read_traj_names
        self.name = name
        try:
            source = spec.source()
            config = source.settings()
        except (FileNotFoundError, DataConfigError) as e:
            raise ExplorerError(409, f"Dataset {name!r} cannot be opened: {e} (fix the server config or "
                                "--dataset; `nwm data check DIR` says what a folder holds).") from e
        self.root = root = source.root
        self.spacing = waypoint_spacing(source.dataset_name,
                                        metric_waypoint_spacing=config.get("metric_waypoint_spacing", 0.25))
        self.transform = config.get("image_transform", "official")
        self.splits: dict[str, list[str]] = {}
        if source.splits.is_dir():
            for d in sorted(source.splits.iterdir()):
                if (d / "traj_names.txt").is_file():
                    names = [n for n in read_traj_names(d) if TRAJ_RE.match(n) and (root / n / "traj_data.pkl").is_file()]
                    if names:
                        self.splits[d.name] = names
        if not self.splits:
            names = [n for n in source.trajectory_names() if TRAJ_RE.match(n)]
            if names:
                self.splits["all"] = names
        if not self.splits:
            raise ExplorerError(409, f"Dataset {name!r} at {root} holds no trajectories (<traj>/traj_data.pkl).")
        self.names = sorted({n for v in self.splits.values() for n in v})
        self.split_of = {n: s for s, v in self.splits.items() for n in v}
        self.has_maps = (root / "trajectories.json").is_file()
        if self.has_maps:
            from nwm.worlds.dataset import oracle_render_settings
            self.render_settings = oracle_render_settings(root)
        self._splits: dict[int, object] = {}
        self._maps: dict[str, object] = {}
        self._lock = threading.Lock()

    def split(self, image_size: int):
        """The TrajectorySplit over every trajectory, frames prepared at ``image_size``."""
        from nwm.data.datasets import TrajectorySplit
        with self._lock:
            if image_size not in self._splits:
                self._splits[image_size] = TrajectorySplit(self.root, self.names, self.spacing,
                                                           image_size=image_size, transform=self.transform)
            return self._splits[image_size]

    def world_map(self, traj: str):
        if not self.has_maps:
            return None
        with self._lock:
            if traj not in self._maps:
                from nwm.worlds.dataset import map_for_trajectory
                try:
                    self._maps[traj] = map_for_trajectory(self.root, traj)
                except (KeyError, FileNotFoundError, ValueError):
                    self._maps[traj] = None
            return self._maps[traj]


class DatasetHost:
    """The configured datasets, opened lazily; every lookup by name (an id), never by path."""

    def __init__(self, specs: dict | None):
        self.specs = dict(specs or {})  # name -> server.settings.DatasetSpec
        self._open: dict[str, _Dataset] = {}
        self._lock = threading.Lock()

    def names(self) -> list[str]:
        return sorted(self.specs)

    def get(self, name: str) -> _Dataset:
        if not isinstance(name, str) or not NAME_RE.match(name) or name not in self.specs:
            raise ExplorerError(404, f"No dataset named {name!r}; configured: {self.names() or 'none'} "
                               "(datasets are set in the server config: `datasets: {name: folder}`).")
        with self._lock:
            if name not in self._open:
                self._open[name] = _Dataset(name, self.specs[name])
            return self._open[name]

    def check_traj(self, ds: _Dataset, traj: str) -> str:
        if not isinstance(traj, str) or not TRAJ_RE.match(traj) or traj not in ds.split_of:
            raise ExplorerError(404, f"Dataset {ds.name!r} has no trajectory {traj!r}.")
        return traj

    # ------------------------------------------------------------------ listings
    def info(self, name: str) -> R.DatasetInfo:
        ds = self.get(name)
        return R.DatasetInfo(name=name, splits={s: len(v) for s, v in ds.splits.items()}, trajectories=len(ds.names),
                             metric_waypoint_spacing=ds.spacing, image_transform=ds.transform, has_maps=ds.has_maps,
                             truth="oracle render of the dataset's map" if ds.has_maps else
                             "nearest recorded frame (by pose)")

    def listing(self) -> list[R.DatasetInfo | R.DatasetUnavailable]:
        out = []
        for name in self.names():
            try:
                out.append(self.info(name))
            except ExplorerError as e:
                out.append(R.DatasetUnavailable(name=name, error=str(e)))
        return out

    def trajectories(self, name: str, split: str | None, offset: int, limit: int, image_size: int) -> R.TrajectoryPage:
        ds = self.get(name)
        if split is not None and split not in ds.splits:
            raise ExplorerError(404, f"Dataset {name!r} has no split {split!r}; it has {sorted(ds.splits)}.")
        names = ds.splits[split] if split else ds.names
        sp = ds.split(image_size)
        rows = [R.TrajectoryRow(name=n, split=ds.split_of[n], length=sp.length(n), map=_map_ref(ds.world_map(n)))
                for n in names[offset:offset + limit]]
        return R.TrajectoryPage(dataset=name, split=split, total=len(names), offset=offset, trajectories=rows)

    def trajectory(self, name: str, traj: str, image_size: int) -> R.TrajectoryDetail:
        ds = self.get(name)
        self.check_traj(ds, traj)
        poses = ds.split(image_size).poses[traj]
        m = ds.world_map(traj)
        return R.TrajectoryDetail(dataset=name, name=traj, split=ds.split_of[traj], length=len(poses),
                                  poses=np.round(poses, 5).tolist(), metric_waypoint_spacing=ds.spacing,
                                  map=_map_ref(m), truth="oracle" if m is not None else "nearest_recorded",
                                  frame_url=f"/api/datasets/{name}/trajectories/{traj}/frames/{{t}}.png")

    # ------------------------------------------------------------------ data
    def resolve(self, ref: DatasetRef, image_size: int):
        """(dataset, split, traj, t, poses (T, 3)) of a dataset frame; t checked."""
        ds = self.get(ref.name)
        traj = self.check_traj(ds, ref.traj)
        sp = ds.split(image_size)
        poses = sp.poses[traj]
        t = ref.t
        if not 0 <= t < len(poses):
            raise ExplorerError(422, f"Trajectory {traj!r} has frames 0..{len(poses) - 1}; there is no frame {t}.")
        return ds, sp, traj, t, poses

    def frames(self, ref: DatasetRef, times, image_size: int) -> np.ndarray:
        _, sp, traj, _, poses = self.resolve(ref, image_size)
        times = np.clip(np.asarray(times, np.int64), 0, len(poses) - 1)
        return sp.frames.frames(traj, times)

    def start_pose(self, ref: DatasetRef, image_size: int) -> np.ndarray:
        _, _, _, t, poses = self.resolve(ref, image_size)
        return poses[t].astype(np.float64)

    def context(self, ref: DatasetRef, context_size: int, image_size: int) -> np.ndarray:
        """The recorded frames t-ctx+1 .. t (the first frame repeated before the trajectory's start)."""
        t = ref.t
        return self.frames(ref, np.arange(t - context_size + 1, t + 1), image_size)

    def recorded_steps(self, ref: DatasetRef, n: int, image_size: int) -> np.ndarray:
        """The recorded per-frame relative poses (n, 3) from frame t on (nwm.data.actions)."""
        _, _, traj, t, poses = self.resolve(ref, image_size)
        if t + n >= len(poses):
            raise ExplorerError(422, f"Trajectory {traj!r} has {len(poses)} frames: from frame {t} at most "
                               f"{len(poses) - 1 - t} steps can be replayed, not {n}.")
        seg = poses[t:t + n + 1]
        return A.relative_pose(seg[:-1], seg[1:])

    def nearest(self, ref: DatasetRef, query_poses, image_size: int) -> tuple[np.ndarray, np.ndarray]:
        """Index (P,) of the recorded frame of the same trajectory nearest each pose, and its distance [m
        + 0.5 m/rad of yaw]."""
        _, _, _, _, poses = self.resolve(ref, image_size)
        q = np.asarray(query_poses, np.float64).reshape(-1, 3)
        dxy = np.hypot(q[:, None, 0] - poses[None, :, 0], q[:, None, 1] - poses[None, :, 1])
        dyaw = np.abs(A.wrap_angle(q[:, None, 2] - poses[None, :, 2]))
        d = dxy + YAW_WEIGHT_M_PER_RAD * dyaw
        idx = d.argmin(1)
        return idx, d[np.arange(len(q)), idx]

    def truth(self, ref: DatasetRef, query_poses, image_size: int, replay_times=None) -> tuple[np.ndarray, dict]:
        """Frames (P, S, S, 3) to compare the predictions at ``query_poses`` with, and what they are."""
        ds, sp, traj, t, poses = self.resolve(ref, image_size)
        q = np.asarray(query_poses, np.float64).reshape(-1, 3)
        if replay_times is not None:
            times = np.asarray(replay_times, np.int64)
            return sp.frames.frames(traj, times), {"kind": "recorded", "indices": times.tolist(),
                                                   "distance": [0.0] * len(times)}
        m = ds.world_map(traj)
        if m is not None:
            from nwm.worlds import render
            return render(m, q, size=image_size, **ds.render_settings), {"kind": "oracle", "map": m.name}
        idx, dist = self.nearest(ref, q, image_size)
        radius = SUPPORT_RADIUS_STEPS * ds.spacing
        return sp.frames.frames(traj, idx), {"kind": "nearest_recorded", "indices": idx.tolist(),
                                             "distance": [round(float(v), 4) for v in dist],
                                             "support_radius_m": round(radius, 4),
                                             "off_support": np.flatnonzero(dist > radius).tolist()}

    def world_of(self, ref: DatasetRef):
        ds = self.get(ref.name)
        return ds.world_map(self.check_traj(ds, ref.traj))


def _map_ref(world_map) -> R.MapRef | None:
    return None if world_map is None else R.MapRef(name=world_map.name, family=world_map.family,
                                                   seed=int(world_map.seed))
