"""`nwm data check`: what a trajectory-folder dataset holds and what is wrong with it, before any training.

:func:`check_data` reads every trajectory's poses (not its frames: only the first frame of a sample of them,
for the image size) and measures what a wrong setting would silently spoil: the step length against the data
config's ``metric_waypoint_spacing`` (actions are divided by it), the yaw convention of every trajectory (the robot
moves along its heading: the official actions assume yaw counter-clockwise from +x, in radians; docs/design.md,
Poses) and the frames' aspect against the transform that will crop them.

The spacing rule, the one this project follows: ``metric_waypoint_spacing`` is the **median length of the moving
steps** (steps longer than 5 % of the spacing) between consecutive frames. Actions are pose changes divided by it,
so a step at the robot's usual speed is an action of about 1, as in the official datasets; stops are left out (a mean
over every step counts them, and comes out short on a robot that often stands still) and so are rare jumps.
"""
from __future__ import annotations

import math
import os
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from nwm.data.datasets import check_action_stats, waypoint_spacing
from nwm.data.source import SPLITS, DataSource
from nwm.data.trajectory_folder import read_frame, read_poses, read_traj_names
from nwm.data.transforms import ASPECT_RATIO

SIZE_SAMPLE = 200        # trajectories whose first frame is read for the image size
MOVING_FRACTION = 0.05   # a step shorter than this fraction of the spacing is standing still
SPACING_TOLERANCE = 1.1  # measured / configured spacing beyond this factor (either way) is reported
HEADING_OK = 0.7         # median cos(travel, yaw) above this: yaw follows the official convention
ASPECT_TOLERANCE = 0.02  # frames within 2 % of 4:3 pass the official crop untouched (near enough)
SHOWN = 5                # names listed in a message before "..."


@dataclass(frozen=True)
class Problem:
    level: Literal["error", "warning"]  # error: the data cannot be used as it is; warning: it can, but look
    message: str


@dataclass(frozen=True)
class SplitReport:
    name: str
    count: int
    missing: list[str]   # listed in the split, not on disk


@dataclass
class DataReport:
    """What :func:`check_data` found; ``ok`` when there is no error."""
    source: DataSource
    trajectories: int = 0
    frames: int = 0
    lengths: tuple[int, int, int] | None = None       # min, median, max frames per trajectory
    image_sizes: dict[str, int] = field(default_factory=dict)  # "WxH" -> sampled trajectories
    config_spacing: float | None = None
    measured_spacing: float | None = None             # median step length of the moving steps, metres
    heading_cos: float | None = None                  # median cos(angle between a step and the yaw before it)
    heading_offset_deg: float | None = None           # mean angle from the yaw to the direction of travel
    against_heading: list[str] = field(default_factory=list)   # trajectories whose median cos is below -HEADING_OK
    image_transform: str | None = None                # what training does to each frame (the data config's)
    splits: list[SplitReport] = field(default_factory=list)
    unsplit: list[str] = field(default_factory=list)  # on disk, in no split
    problems: list[Problem] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not any(p.level == "error" for p in self.problems)

    def error(self, message: str) -> None:
        self.problems.append(Problem("error", message))

    def warn(self, message: str) -> None:
        self.problems.append(Problem("warning", message))


def _listed(names) -> str:
    names = list(names)
    return ", ".join(names[:SHOWN]) + (f", ... ({len(names)} in all)" if len(names) > SHOWN else "")


def check_data(source: DataSource) -> DataReport:
    """Check the dataset at ``source``; every finding is in the report, nothing is raised for bad data."""
    report = DataReport(source)
    poses = _read_trajectories(source, report)
    _check_settings(source, report)
    if poses:
        _measure_poses(poses, report)
        _sample_image_sizes(source, list(poses), report)
    _check_splits(source, set(poses), report)
    return report


def _read_trajectories(source: DataSource, report: DataReport) -> dict[str, np.ndarray]:
    poses, unreadable, incomplete = {}, [], []
    folders = [source.root / name for name in source.trajectory_names()]
    for folder in folders:
        try:
            poses[folder.name] = read_poses(folder)
        except Exception as error:  # a broken pickle is a finding, whatever it raises
            unreadable.append(f"{folder.name} ({error})")
            continue
        files = set(os.listdir(folder))
        if any(f"{i}.jpg" not in files for i in range(len(poses[folder.name]))):
            incomplete.append(folder.name)
    if not folders:
        report.error(f"{source.root} holds no trajectory folders (<traj>/traj_data.pkl with <traj>/0.jpg ...)")
    if unreadable:
        report.error(f"unreadable traj_data.pkl in {_listed(unreadable)}")
    if incomplete:
        report.error(f"trajectories without a frame <i>.jpg for every pose: {_listed(incomplete)}")
    lengths = [len(p) for p in poses.values()]
    report.trajectories, report.frames = len(poses), int(sum(lengths))
    if lengths:
        report.lengths = (min(lengths), int(np.median(lengths)), max(lengths))
    return poses


def _check_settings(source: DataSource, report: DataReport) -> None:
    try:
        settings = source.settings()
        check_action_stats(settings, source.data_config)
        report.config_spacing = waypoint_spacing(source.dataset_name, settings)
        report.image_transform = settings.get("image_transform", "official")
    except ValueError as error:
        report.error(str(error))


def _measure_poses(poses: dict[str, np.ndarray], report: DataReport) -> None:
    steps = np.concatenate([np.diff(p[:, :2], axis=0) for p in poses.values()])
    yaws = np.concatenate([p[:-1, 2] for p in poses.values()])
    owner = np.concatenate([np.full(len(p) - 1, i) for i, p in enumerate(poses.values())])
    lengths = np.linalg.norm(steps, axis=1)
    reference = report.config_spacing or float(np.median(lengths)) or 1.0
    moving = lengths > MOVING_FRACTION * reference
    if not moving.any():
        report.error("the robot never moves: every step between consecutive poses is (nearly) zero")
        return
    report.measured_spacing = float(np.median(lengths[moving]))
    if report.config_spacing is not None:
        ratio = report.measured_spacing / report.config_spacing
        if not 1 / SPACING_TOLERANCE < ratio < SPACING_TOLERANCE:
            report.warn(f"the poses move a median {report.measured_spacing:.3g} m per frame but "
                        f"metric_waypoint_spacing is {report.config_spacing:g} ({ratio:.2f}x, more than "
                        f"{SPACING_TOLERANCE - 1:.0%} off): actions are divided by the spacing, so set it to "
                        f"{report.measured_spacing:.3g}, the median moving step (and check that positions are in "
                        "metres, sampled at 4 Hz)")
    offset = np.arctan2(steps[moving, 1], steps[moving, 0]) - yaws[moving]
    cos = np.cos(offset)
    report.heading_cos = float(np.median(cos))
    report.heading_offset_deg = math.degrees(math.atan2(np.sin(offset).mean(), np.cos(offset).mean()))
    names, mover = list(poses), owner[moving]
    report.against_heading = [names[i] for i in np.unique(mover) if np.median(cos[mover == i]) < -HEADING_OK]
    if np.abs(yaws).max() > 2 * math.pi + 0.1:
        report.warn(f"yaw reaches {np.abs(yaws).max():.1f}, beyond 2 pi: it may be in degrees (the code expects "
                    "radians) or unwrapped")
    against = float(np.mean(cos < -HEADING_OK))
    if against > 0.5:
        report.error(f"the robot moves against its heading in {against:.0%} of its moving steps (median cos "
                     f"{report.heading_cos:.2f}, in {len(report.against_heading)} of {len(poses)} trajectories): "
                     "yaw is off by 180 degrees, or the robot drives backwards; the actions would point the "
                     "wrong way")
    elif report.against_heading:
        report.warn(f"{len(report.against_heading)} of {len(poses)} trajectories move against their heading "
                    f"(yaw off by 180 degrees, or driven backwards): {_listed(report.against_heading)}; fix or "
                    "leave them out of the splits")
    if against <= 0.5 and -HEADING_OK <= report.heading_cos < HEADING_OK:
        report.warn(f"the robot moves about {report.heading_offset_deg:.0f} degrees away from its heading (median "
                    f"cos {report.heading_cos:.2f}, +1 expected): yaw may be measured from another axis, clockwise, "
                    "or in degrees; the code expects radians counter-clockwise from +x")


def _sample_image_sizes(source: DataSource, names: list[str], report: DataReport) -> None:
    sample = names[::max(1, len(names) // SIZE_SAMPLE)]
    sizes = Counter()
    for name in sample:
        try:
            height, width = read_frame(source.root / name, 0).shape[:2]
            sizes[f"{width}x{height}"] += 1
        except FileNotFoundError:
            pass  # reported with the incomplete trajectories
    report.image_sizes = dict(sizes.most_common())
    if report.image_transform == "official":
        cropped = [size for size in sizes if abs(_aspect(size) / ASPECT_RATIO - 1) > ASPECT_TOLERANCE]
        if cropped:
            aspect = _aspect(cropped[0])
            lost = 1 - min(aspect, ASPECT_RATIO) / max(aspect, ASPECT_RATIO)
            report.warn(f"frames of {_listed(cropped)} are not 4:3, and the official transform (the data config "
                        f"has no image_transform) centre-crops them to 4:3, cutting {lost:.0%} of {cropped[0]}, then "
                        "stretches them square: set image_transform: resize in the data config's section to "
                        "squash whole frames instead")


def _aspect(size: str) -> float:
    width, height = map(int, size.split("x"))
    return width / height


def _check_splits(source: DataSource, on_disk: set[str], report: DataReport) -> None:
    listed = {}
    for split in SPLITS:
        try:
            listed[split] = read_traj_names(source.split_dir(split))
        except FileNotFoundError as error:
            report.error(str(error))
    for split, names in listed.items():
        missing = [n for n in names if n not in on_disk]
        report.splits.append(SplitReport(split, len(names), missing))
        if missing:
            report.error(f"the {split} split lists trajectories that are not in {source.root}: {_listed(missing)}")
        if not names:
            report.error(f"the {split} split ({source.splits / split / 'traj_names.txt'}) lists no trajectory")
    if len(listed) == len(SPLITS):
        both = sorted(set(listed["train"]) & set(listed["test"]))
        if both:
            report.warn(f"trajectories in both train and test: {_listed(both)}")
    if listed:
        report.unsplit = sorted(on_disk - {n for names in listed.values() for n in names})
        if report.unsplit:
            report.warn(f"trajectories on disk in no split: {_listed(report.unsplit)}")
