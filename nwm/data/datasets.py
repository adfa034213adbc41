"""Torch datasets over trajectory folders: training windows and the paper's evaluation protocols.

One trajectory-folder dataset (the embedded world's, or a real one processed by NoMaD's scripts:
RECON, SCAND, TartanDrive, SACSon/HuRoN, GO Stanford) is opened as a :class:`TrajectorySplit` — its
root folder, the trajectory names of one split, their poses, the dataset's ``metric_waypoint_spacing``
and a :class:`FrameStore` that loads frames lazily from jpgs or preloads them all. Every dataset here
reads that split; all pose maths goes through :mod:`nwm.data.actions` and all image preparation through
:mod:`nwm.data.transforms`.

Items are dicts of tensors (images float32 in [-1, 1], actions float32, world poses float64) plus the
trajectory name and ``curr_time`` (the index of the last context frame), so they collate with the
default ``DataLoader`` collate.

The planning eval's examples (docs/reference.md, CEM planning) start from :func:`build_eval_index` too, but the rule that picks
them scores trajectories, so they live above the metrics, in :mod:`nwm.planning.navigation_set`.

Reference: docs/reference.md, Training windows; Evaluation datasets and the delta quirk; Evaluation scripts.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset
from tqdm.auto import tqdm

from nwm.data import actions
from nwm.data.trajectory_folder import (read_data_config, read_frame, read_poses,
                                        read_traj_names, safe_load_pickle)
from nwm.data.transforms import frame_transform, images_to_tensor, to_tensor

# metric_waypoint_spacing (metres between consecutive 4 Hz frames) of the official data_config.yaml.
OFFICIAL_WAYPOINT_SPACING = {
    "recon": 0.25, "scand": 0.38, "tartan_drive": 0.72, "go_stanford": 0.12, "sacson": 0.255,
}
INPUT_FPS = 4  # every NWM / NoMaD dataset is sampled at 4 Hz


def waypoint_spacing(dataset_name: str | None = None, data_config: dict | None = None,
                     metric_waypoint_spacing: float | None = None) -> float:
    """The dataset's spacing: an explicit value, else its data-config entry, else the official table."""
    if metric_waypoint_spacing is not None:
        return float(metric_waypoint_spacing)
    if data_config is not None and "metric_waypoint_spacing" in data_config:
        return float(data_config["metric_waypoint_spacing"])
    if dataset_name in OFFICIAL_WAYPOINT_SPACING:
        return OFFICIAL_WAYPOINT_SPACING[dataset_name]
    raise ValueError(f"no metric_waypoint_spacing for dataset {dataset_name!r}: give one, or a data config "
                     f"that has it (official datasets: {sorted(OFFICIAL_WAYPOINT_SPACING)})")


def check_action_stats(data_config: dict, path) -> None:
    """ValueError unless a dataset's settings have the official action_stats (or none)."""
    # actions.py hard-codes the official stats; a config that says otherwise must not pass silently.
    stats = data_config.get("action_stats")
    if stats is not None and (tuple(stats["min"]) != actions.ACTION_MIN or tuple(stats["max"]) != actions.ACTION_MAX):
        raise ValueError(f"{path}: action_stats {stats} differ from the official min {actions.ACTION_MIN} / "
                         f"max {actions.ACTION_MAX}, which is all this code supports")


class FrameStore:
    """The frames of a set of trajectories, prepared (transform + resize) to uint8 (S, S, 3).

    Frames are read from ``<root>/<traj>/<t>.jpg`` on demand; :meth:`preload` reads every frame once into
    one uint8 array (the embedded datasets are small: 50k frames of 64x64 are 600 MB), after which no
    file is touched. DataLoader workers forked after a preload share that array.
    """

    def __init__(self, root, lengths: dict[str, int], image_size: int, transform: str = "official"):
        self.root = Path(root)
        self.lengths = dict(lengths)
        self.image_size = int(image_size)
        self.transform = transform
        self._prepare = frame_transform(transform)
        self._cache: np.ndarray | None = None  # (total frames, S, S, 3) uint8 once preloaded
        self._start: dict[str, int] = {}

    @property
    def preloaded(self) -> bool:
        return self._cache is not None

    @property
    def nbytes(self) -> int:
        """Bytes a preload takes (or took)."""
        return sum(self.lengths.values()) * self.image_size ** 2 * 3

    def _load(self, name: str, t: int) -> np.ndarray:
        return self._prepare(read_frame(self.root / name, t), self.image_size)

    def preload(self, progress: bool = True) -> "FrameStore":
        """Read and prepare every frame of every trajectory into memory; shows a progress bar."""
        total = sum(self.lengths.values())
        cache = np.empty((total, self.image_size, self.image_size, 3), np.uint8)
        start = {}
        with tqdm(total=total, desc=f"loading frames ({self.nbytes / 2**20:.0f} MiB)", unit="frame",
                  disable=not progress) as bar:
            row = 0
            for name, length in self.lengths.items():
                start[name] = row
                for t in range(length):
                    cache[row + t] = self._load(name, t)
                row += length
                bar.update(length)
        self._cache, self._start = cache, start
        return self

    def frames(self, name: str, times: Sequence[int]) -> np.ndarray:
        """uint8 frames (n, S, S, 3) of trajectory ``name`` at frame indices ``times``."""
        if self._cache is not None:
            return self._cache[self._start[name] + np.asarray(times, np.int64)]
        return np.stack([self._load(name, int(t)) for t in times])


class TrajectorySplit:
    """One split of a trajectory-folder dataset: names, poses (T, 3) per trajectory, spacing, frames.

    ``transform`` is "official" (4:3 centre crop, then squash: real data) or "resize" (squash only:
    the embedded world's square frames, which a 4:3 crop would cut).
    """

    def __init__(self, root, names: Sequence[str], metric_waypoint_spacing: float, *, image_size: int = 64,
                 transform: str = "official", preload: bool = False, progress: bool = True):
        self.root = Path(root)
        self.names = list(names)
        if not self.names:
            raise ValueError(f"no trajectories given for the dataset at {self.root}")
        self.spacing = float(metric_waypoint_spacing)
        self.poses = {name: read_poses(self.root / name) for name in self.names}  # name -> (T, 3)
        self.frames = FrameStore(self.root, {n: len(p) for n, p in self.poses.items()}, image_size, transform)
        if preload:
            self.frames.preload(progress)

    @classmethod
    def open(cls, root, split_dir, *, dataset_name: str | None = None, data_config=None,
             metric_waypoint_spacing: float | None = None, names_file: str = "traj_names.txt",
             image_size: int = 64, transform: str | None = None, preload: bool = False,
             progress: bool = True) -> "TrajectorySplit":
        """Open the split listed in ``<split_dir>/<names_file>``.

        The spacing is ``metric_waypoint_spacing`` if given, else the ``dataset_name`` entry of the data
        config (a data_config.yaml path), else the official value for ``dataset_name``. ``transform``
        defaults to the config entry's ``image_transform`` key, else "official".
        """
        config = {}
        if data_config is not None:
            config = read_data_config(data_config, dataset_name)
            check_action_stats(config, data_config)
        names_path = Path(split_dir) / names_file
        if not names_path.is_file():
            raise FileNotFoundError(f"the split has no names file {names_path}; list the trajectory folders "
                                    "one per line in it")
        return cls(root, read_traj_names(split_dir, names_file),
                   waypoint_spacing(dataset_name, config, metric_waypoint_spacing),
                   image_size=image_size, transform=transform or config.get("image_transform", "official"),
                   preload=preload, progress=progress)

    def length(self, name: str) -> int:
        return len(self.poses[name])


class EvalEntry(NamedTuple):
    """One evaluation example, as in the official predefined-index pickles."""
    traj_name: str
    curr_time: int  # index of the last context frame
    min_goal_offset: int
    max_goal_offset: int


def build_eval_index(split: TrajectorySplit, len_traj_pred: int, *, context_size: int = 4, start: int = 3,
                     stride: int = 8, n: int | None = None, seed: int = 0,
                     goal_offsets: tuple[int, int] | None = None) -> list[EvalEntry]:
    """Evaluation examples like the official predefined ones: curr_time = start, start + stride, ...

    Every entry has ``context_size`` frames up to curr_time and ``len_traj_pred`` frames after it; its
    (min, max) goal offsets are ``goal_offsets``, by default (1, len_traj_pred). With ``n``, a seeded
    subset of n entries is kept, in index order.
    """
    if start < context_size - 1:
        raise ValueError(f"start {start} leaves fewer than context_size={context_size} context frames")
    low, high = goal_offsets or (1, len_traj_pred)
    entries = [EvalEntry(name, t, low, high) for name in split.names
               for t in range(start, split.length(name) - len_traj_pred, stride)]
    return entries if n is None else subsample(entries, n, seed)


def subsample(entries: Sequence[EvalEntry], n: int, seed: int = 0) -> list[EvalEntry]:
    """A deterministic subset of ``n`` entries (all of them if there are fewer), in their original order."""
    if n >= len(entries):
        return list(entries)
    keep = np.sort(np.random.default_rng(seed).choice(len(entries), n, replace=False))
    return [entries[i] for i in keep]


def load_eval_index(path) -> list[EvalEntry]:
    """An official predefined index pickle: a list of (traj_name, curr_time, min_goal, max_goal)."""
    raw = safe_load_pickle(path)
    try:
        return [EvalEntry(str(name), int(t), int(lo), int(hi)) for name, t, lo, hi in raw]
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path} is not an eval index (a list of (traj_name, curr_time, min_goal_offset, "
                         f"max_goal_offset) tuples): {e}") from e


class _WindowDataset(Dataset):
    """A dataset of windows (context frames up to curr_time) over a :class:`TrajectorySplit`."""

    def __init__(self, split: TrajectorySplit, context_size: int):
        if context_size < 1:
            raise ValueError(f"context_size must be at least 1, got {context_size}")
        self.split = split
        self.context_size = context_size

    def _images(self, name: str, times) -> torch.Tensor:
        return images_to_tensor(self.split.frames.frames(name, times))

    def _window(self, name: str, curr: int) -> dict:
        times = np.arange(curr - self.context_size + 1, curr + 1)
        return {"context": self._images(name, times),  # (ctx, 3, S, S)
                "context_poses": torch.from_numpy(self.split.poses[name][times]),  # (ctx, 3) world
                "traj_name": name, "curr_time": curr}


class TrainingDataset(_WindowDataset):
    """The official training windows (docs/reference.md, Training windows): a context and ``goals_per_obs`` targets at random offsets.

    Index: for each trajectory of length L, curr_time = context_size-1, ..., L-len_traj_pred-1 (every
    ``stride``-th). Each item draws ``goals_per_obs`` integer offsets uniformly, with replacement, in
    [max(min_offset, -curr_time), min(max_offset, L-curr_time-1)]; negative offsets reach past frames
    and 0 the current one (use min_offset=1 for future targets only). With ``pinned_offset`` (a departure, for
    a fine-tune on the planners' horizon) the first goal sits at that offset wherever the window reaches it.

    Randomness: with ``seed`` an item's offsets depend only on (seed, epoch, index) — call
    :meth:`set_epoch` each epoch; without, they come from torch's global RNG, which DataLoader seeds
    differently in every worker.

    Item: context (ctx, 3, S, S), targets (G, 3, S, S), actions (G, 3) official normalised actions from
    the pose at curr_time, rel_t (G,) = offset/128, offsets (G,) int64, context_poses (ctx, 3) and
    target_poses (G, 3) world poses, traj_name, curr_time.
    """

    def __init__(self, split: TrajectorySplit, *, context_size: int = 4, len_traj_pred: int = 64,
                 min_offset: int = -64, max_offset: int = 64, goals_per_obs: int = 4, stride: int = 1,
                 seed: int | None = None, pinned_offset: int | None = None):
        super().__init__(split, context_size)
        if min_offset > max_offset:
            raise ValueError(f"min_offset {min_offset} is above max_offset {max_offset}")
        if pinned_offset is not None and not min_offset <= pinned_offset <= max_offset:
            raise ValueError(f"pinned_offset {pinned_offset} is outside [{min_offset}, {max_offset}]")
        self.goals_per_obs, self.seed, self.epoch = goals_per_obs, seed, 0
        self.pinned_offset = pinned_offset
        names, currs, lows, highs = [], [], [], []
        for i, name in enumerate(split.names):
            length = split.length(name)
            curr = np.arange(context_size - 1, length - len_traj_pred, stride)
            names.append(np.full(len(curr), i))
            currs.append(curr)
            lows.append(np.maximum(min_offset, -curr))
            highs.append(np.minimum(max_offset, length - curr - 1))
        self._traj, self._curr, self._low, self._high = (np.concatenate(a) for a in (names, currs, lows, highs))
        if len(self._curr) == 0:
            raise ValueError(f"no trajectory is longer than context_size-1+len_traj_pred = "
                             f"{context_size - 1 + len_traj_pred} frames")
        if np.any(self._low > self._high):
            raise ValueError(f"offsets [{min_offset}, {max_offset}] are out of reach of some windows; "
                             f"keep min_offset <= len_traj_pred={len_traj_pred} and "
                             f"max_offset >= {-(context_size - 1)}")

    def __len__(self) -> int:
        return len(self._curr)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def offset_range(self, index: int) -> tuple[int, int]:
        """The inclusive range item ``index`` draws its offsets from."""
        return int(self._low[index]), int(self._high[index])

    def _generator(self, index: int) -> torch.Generator | None:
        if self.seed is None:
            return None
        state = np.random.SeedSequence([self.seed, self.epoch, index]).generate_state(1, np.uint64)[0]
        return torch.Generator().manual_seed(int(state))

    def draw(self, index: int, generator: torch.Generator | None = None) -> tuple[str, int, np.ndarray]:
        """Item ``index``'s trajectory, curr_time and freshly drawn goal offsets (G,), without images:
        what a trainer that reads pre-encoded latents needs."""
        name, curr = self.split.names[self._traj[index]], int(self._curr[index])
        low, high = self.offset_range(index)
        offsets = torch.randint(low, high + 1, (self.goals_per_obs,), generator=generator)
        if self.pinned_offset is not None and low <= self.pinned_offset <= high:
            offsets[0] = self.pinned_offset
        return name, curr, offsets.numpy()

    def __getitem__(self, index: int) -> dict:
        name, curr, offsets = self.draw(index, self._generator(index))
        offsets = torch.from_numpy(offsets)
        poses, times = self.split.poses[name], curr + offsets.numpy()
        target_poses = poses[times]  # (G, 3)
        item = self._window(name, curr)
        item.update(
            targets=self._images(name, times),
            actions=torch.from_numpy(actions.poses_to_action(poses[curr], target_poses, self.split.spacing)).float(),
            rel_t=actions.relative_time(offsets.float()),
            offsets=offsets,
            target_poses=torch.from_numpy(target_poses),
        )
        return item


def collate(dataset, indices) -> dict:
    """Items ``indices`` of an eval dataset as one batch: tensors stacked, other values (names) listed."""
    items = [dataset[i] for i in indices]
    return {key: torch.stack([it[key] for it in items]) if isinstance(items[0][key], torch.Tensor)
            else [it[key] for it in items] for key in items[0]}


class EvalDataset(_WindowDataset):
    """Evaluation examples from an index (predefined, or built with start 3 / stride 8); each protocol's
    dataset subclasses it with its ``__getitem__``."""

    def __init__(self, split: TrajectorySplit, index: Sequence[EvalEntry], context_size: int,
                 len_traj_pred: int):
        super().__init__(split, context_size)
        self.len_traj_pred = len_traj_pred
        for e in index:
            if e.traj_name not in split.poses:
                raise ValueError(f"eval entry {e} names a trajectory that is not in the split")
            if e.curr_time < context_size - 1 or e.curr_time + len_traj_pred >= split.length(e.traj_name):
                raise ValueError(f"eval entry {e} needs frames {e.curr_time - context_size + 1}.."
                                 f"{e.curr_time + len_traj_pred}, but {e.traj_name} has "
                                 f"{split.length(e.traj_name)} frames")
        self.index = list(index)
        if not self.index:
            raise ValueError("the evaluation index is empty: are the trajectories long enough?")

    def __len__(self) -> int:
        return len(self.index)


class TimeEvalDataset(EvalDataset):
    """One-shot prediction at several horizons (the paper's time eval; docs/reference.md, Evaluation scripts).

    ``horizons`` are in frames: the official 1, 2, 4, 8, 16 s at 4 fps are k = 4, 8, 16, 32, 64 (the
    default); the embedded world uses k = 1, 2, 4, 8.

    Item: context (ctx, 3, S, S), targets (K, 3, S, S) frames curr+k, actions (K, 3) official normalised
    actions from the pose at curr_time to that at curr+k (= the official sum of the first k deltas),
    rel_t (K,) = k/128, horizons (K,), context_poses (ctx, 3), target_poses (K, 3), traj_name, curr_time.
    """

    def __init__(self, split: TrajectorySplit, index: Sequence[EvalEntry] | None = None, *,
                 horizons: Sequence[int] = (4, 8, 16, 32, 64), context_size: int = 4,
                 n: int | None = 500, seed: int = 0):
        self.horizons = np.asarray(horizons, np.int64)
        if len(self.horizons) == 0 or self.horizons.min() < 1:
            raise ValueError(f"horizons must be positive frame counts, got {list(horizons)}")
        len_traj_pred = int(self.horizons.max())
        if index is None:
            index = build_eval_index(split, len_traj_pred, context_size=context_size, n=n, seed=seed)
        super().__init__(split, index, context_size, len_traj_pred)

    def __getitem__(self, i: int) -> dict:
        entry = self.index[i]
        poses, times = self.split.poses[entry.traj_name], entry.curr_time + self.horizons
        item = self._window(entry.traj_name, entry.curr_time)
        item.update(
            targets=self._images(entry.traj_name, times),
            actions=torch.from_numpy(
                actions.poses_to_action(poses[entry.curr_time], poses[times], self.split.spacing)).float(),
            rel_t=actions.relative_time(torch.from_numpy(self.horizons).float()),
            horizons=torch.from_numpy(self.horizons),
            target_poses=torch.from_numpy(poses[times]),
        )
        return item


class RolloutEvalDataset(EvalDataset):
    """Autoregressive rollouts following the ground-truth path (paper's rollout eval at 1 and 4 fps).

    Steps are ``stride = 4 / fps`` frames apart; ``steps`` defaults to 16 s worth (16 at 1 fps, 64 at
    4 fps).

    Item: context (ctx, 3, S, S), targets (n, 3, S, S) the GT frames curr + stride*i for i = 1..n,
    actions (n, 3) in OUR convention — step i's pose relative to step i-1's pose (step 0 = curr_time),
    normalised: what the model gets when fed autoregressively, exactly as in training — rel_t (n,) =
    stride/128, context_poses (ctx, 3), target_poses (n, 3), frame_steps (stride n, 3) the metric pose of
    every frame after curr_time w.r.t. the one before it (what ``WorldModel.rollout`` takes and composes per
    stride), traj_name, curr_time.

    With ``official_deltas=True`` the item also has ``official_deltas`` (n, 3), the official code's
    quirky deltas (docs/reference.md, Evaluation datasets and the delta quirk): first differences of the normalised cumulative relative poses a_i (all in the
    curr_time frame), with a zero prepended. Step 1 gets normalised(a_1); later steps get
    2(a_i - a_{i-1}) / (max - min), still in the start frame and without the affine offset (straight at
    1 spacing/step: 0.267 instead of -0.067). Use them only to match the official rollout numbers.
    """

    def __init__(self, split: TrajectorySplit, index: Sequence[EvalEntry] | None = None, *, fps: int = 4,
                 steps: int | None = None, context_size: int = 4, official_deltas: bool = False,
                 n: int | None = 150, seed: int = 0):
        if fps < 1 or INPUT_FPS % fps:
            raise ValueError(f"fps must divide the data rate {INPUT_FPS}, got {fps}")
        self.fps, self.stride = fps, INPUT_FPS // fps
        self.steps = 16 * fps if steps is None else steps
        self.official_deltas = official_deltas
        len_traj_pred = self.stride * self.steps
        if index is None:
            index = build_eval_index(split, len_traj_pred, context_size=context_size, n=n, seed=seed)
        super().__init__(split, index, context_size, len_traj_pred)

    def __getitem__(self, i: int) -> dict:
        entry = self.index[i]
        poses = self.split.poses[entry.traj_name]
        times = entry.curr_time + self.stride * np.arange(self.steps + 1)  # step 0 = curr_time
        path = poses[times]  # (n+1, 3)
        every_frame = poses[times[0]:times[-1] + 1]  # (stride n + 1, 3)
        item = self._window(entry.traj_name, entry.curr_time)
        item.update(
            targets=self._images(entry.traj_name, times[1:]),
            actions=torch.from_numpy(actions.poses_to_action(path[:-1], path[1:], self.split.spacing)).float(),
            rel_t=torch.full((self.steps,), actions.relative_time(self.stride)),
            target_poses=torch.from_numpy(path[1:]),
            frame_steps=torch.from_numpy(actions.relative_pose(every_frame[:-1], every_frame[1:])).float(),
        )
        if self.official_deltas:
            cumulative = actions.poses_to_action(path[0], path[1:], self.split.spacing)  # (n, 3) normalised a_i
            item["official_deltas"] = torch.from_numpy(
                np.diff(cumulative, axis=0, prepend=np.zeros((1, 3)))).float()
        return item
