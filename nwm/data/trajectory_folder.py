"""The NWM / NoMaD trajectory-folder format: read and write, safely.

Layout (docs/reference.md, Data files and splits)::

    <root>/<traj>/0.jpg, 1.jpg, ..., T-1.jpg
    <root>/<traj>/traj_data.pkl        {"position": (T, 2) float, "yaw": (T,) float}
    <split_dir>/traj_names.txt         one trajectory folder name per line

The official files are pickles; they are read with a restricted unpickler that admits only numpy
arrays and scalars and plain Python containers, never arbitrary objects (docs/design.md, Checkpoints).
"""
from __future__ import annotations

import io
import pickle
from pathlib import Path

import cv2
import numpy as np
import yaml

from nwm.fileio import atomic_write_bytes

JPEG_QUALITY = 95


class UnsafePickleError(pickle.UnpicklingError):
    """A pickle asked for something other than numpy arrays and plain containers."""


class _RestrictedUnpickler(pickle.Unpickler):
    # The globals a numpy array / scalar pickle needs, and nothing else.
    _ALLOWED = {
        ("numpy", "ndarray"), ("numpy", "dtype"), ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"), ("numpy", "float64"), ("numpy", "float32"),
        ("numpy", "int64"), ("numpy", "int32"), ("builtins", "complex"),
    }

    def find_class(self, module, name):
        if (module, name) in self._ALLOWED:
            return super().find_class(module, name)
        raise UnsafePickleError(
            f"refusing to unpickle {module}.{name}: only numpy arrays, numbers, strings, lists, "
            "tuples and dicts are allowed in NWM data files")


def safe_load_pickle(path_or_bytes):
    """Load a data pickle (traj_data.pkl, eval-index .pkl) admitting only data types."""
    if isinstance(path_or_bytes, (bytes, bytearray)):
        return _RestrictedUnpickler(io.BytesIO(path_or_bytes)).load()
    with open(path_or_bytes, "rb") as f:
        return _RestrictedUnpickler(f).load()


def write_trajectory(root, name: str, frames: np.ndarray, poses: np.ndarray) -> Path:
    """Write one trajectory: ``frames`` uint8 (T, H, W, 3) RGB, ``poses`` (T, 3) = (x, y, yaw)."""
    if frames.shape[0] != poses.shape[0]:
        raise ValueError(f"{frames.shape[0]} frames but {poses.shape[0]} poses")
    folder = Path(root) / name
    folder.mkdir(parents=True, exist_ok=True)
    for i, frame in enumerate(frames):
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise IOError(f"could not encode frame {i} of {name}")
        atomic_write_bytes(folder / f"{i}.jpg", buf.tobytes())
    traj_data = {"position": np.asarray(poses[:, :2], np.float64), "yaw": np.asarray(poses[:, 2], np.float64)}
    atomic_write_bytes(folder / "traj_data.pkl", pickle.dumps(traj_data, protocol=4))
    return folder


def read_poses(folder) -> np.ndarray:
    """(T, 3) poses of a trajectory folder; ``yaw`` may be (T,) or (T, 1) as in NoMaD's files."""
    data = safe_load_pickle(Path(folder) / "traj_data.pkl")
    if not isinstance(data, dict) or "position" not in data or "yaw" not in data:
        raise ValueError(f"{folder}/traj_data.pkl must be a dict with 'position' and 'yaw'")
    position = np.asarray(data["position"], np.float64).reshape(-1, 2)
    yaw = np.asarray(data["yaw"], np.float64).reshape(-1)
    if len(position) != len(yaw):
        raise ValueError(f"{folder}/traj_data.pkl: {len(position)} positions but {len(yaw)} yaws")
    return np.concatenate([position, yaw[:, None]], 1)


class MissingFrame(FileNotFoundError):
    """A frame a trajectory's poses need that is not there (or not an image), said as what to do."""


def read_frame(folder, index: int) -> np.ndarray:
    """uint8 (H, W, 3) RGB frame ``index`` of a trajectory folder."""
    path = Path(folder) / f"{index}.jpg"
    image = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None   # (no OpenCV warning when absent)
    if image is None:
        raise MissingFrame(f"missing or unreadable frame {path}: every pose of {Path(folder).name} needs its "
                           f"<i>.jpg; `nwm data check {Path(folder).parent}` lists the incomplete trajectories "
                           "(restore the frame, or leave the trajectory out of the splits)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def write_traj_names(split_dir, names, filename: str = "traj_names.txt") -> None:
    atomic_write_bytes(Path(split_dir) / filename, ("\n".join(names) + "\n").encode())


def read_traj_names(split_dir, filename: str = "traj_names.txt") -> list[str]:
    """Trajectory names of a split; ``filename`` may name another list (e.g. rollout_traj_names.txt)."""
    path = Path(split_dir) / filename
    return [line.strip() for line in path.read_text().splitlines() if line.strip()]


def write_data_config(path, name: str, metric_waypoint_spacing: float, **extra) -> None:
    """A data config in the official data_config.yaml shape (action_stats + spacing), plus extras."""
    from nwm.data.actions import ACTION_MAX, ACTION_MIN
    config = {name: {"metric_waypoint_spacing": float(metric_waypoint_spacing),
                     "action_stats": {"min": list(ACTION_MIN), "max": list(ACTION_MAX)}, **extra}}
    atomic_write_bytes(Path(path), yaml.safe_dump(config, sort_keys=False).encode())


class DataConfigError(ValueError):
    """A data_config.yaml that cannot give one dataset's settings: not a mapping, no such dataset, or several."""


# Top-level keys of the official data_config.yaml that all its datasets share; every other key is a dataset.
SHARED_DATA_CONFIG_KEYS = ("action_stats",)


def read_data_config(path, name: str | None = None) -> dict:
    """The settings of dataset ``name`` in a data_config.yaml (docs/design.md, Data layout).

    Three shapes are read: the official one (top-level ``action_stats`` shared by one section per dataset: the
    section, with the shared ``action_stats`` filled in unless it has its own), the project's own (one section
    holding its own ``action_stats``) and a single dataset's flat file (``metric_waypoint_spacing`` at the top,
    which ``name`` cannot pick among). ``name`` may be left out when the file has one dataset.
    """
    try:
        config = yaml.safe_load(Path(path).read_text())
    except yaml.YAMLError as error:
        raise DataConfigError(f"{path} is not valid YAML: {error}") from None
    if not isinstance(config, dict):
        raise DataConfigError(f"{path} must be a mapping of dataset sections (key: value lines), got {config!r}")
    if "metric_waypoint_spacing" in config:
        return config
    shared = {key: config[key] for key in SHARED_DATA_CONFIG_KEYS if key in config}
    datasets = sorted(key for key in config if key not in shared)
    shared_note = (f" (top-level keys {', '.join(shared)} are shared settings, not datasets)" if shared else "")
    if name is None:
        if len(datasets) != 1:
            found = f"has datasets {datasets}" if datasets else "has no dataset section"
            raise DataConfigError(f"{path} {found}{shared_note}; name one with --dataset "
                                  "(data.dataset_name in a training config)")
        name = datasets[0]
    if name not in datasets:
        raise DataConfigError(f"dataset {name!r} is not in {path}: it has datasets {datasets}{shared_note}")
    section = config[name]
    if not isinstance(section, dict):
        raise DataConfigError(f"{path}: dataset {name!r} must be a section (key: value lines, e.g. "
                              f"metric_waypoint_spacing: 0.25), got {section!r}")
    return {**shared, **section}
