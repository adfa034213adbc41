"""Where a trajectory-folder dataset lives: the four data options of every command that takes data, as paths.

The options (docs/design.md, Data layout), spelled the same everywhere: the data folder (``<traj>/<i>.jpg`` and
``<traj>/traj_data.pkl``), the split folder holding ``train/`` and ``test/`` with their ``traj_names.txt``
(default ``<data>/splits``; the official ``data_splits/<dataset>`` anywhere), the dataset's name in the data
config (needed when it has several) and the data config file (default ``<data>/data_config.yaml`` when there
is one; without one the spacing comes from the official table by the dataset's name).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nwm.data.datasets import TrajectorySplit
from nwm.data.trajectory_folder import read_data_config, write_traj_names

SPLITS = ("train", "test")


@dataclass(frozen=True)
class DataSource:
    """A dataset's resolved paths; :meth:`from_options` checks that the ones named exist."""
    root: Path
    splits: Path
    dataset_name: str | None = None
    data_config: Path | None = None

    @classmethod
    def from_options(cls, data, splits=None, dataset: str | None = None, data_config=None) -> "DataSource":
        """The dataset of the four data options (None: their defaults); a missing folder or file raises
        FileNotFoundError saying which option named it."""
        root = Path(data)
        if not root.is_dir():
            raise FileNotFoundError(f"the data folder {root} does not exist (it should hold one folder per "
                                    "trajectory: <traj>/0.jpg ... and <traj>/traj_data.pkl)")
        if data_config is not None and not Path(data_config).is_file():
            raise FileNotFoundError(f"the data config {data_config} does not exist (--data-config / "
                                    "data.data_config names a data_config.yaml)")
        default_config = root / "data_config.yaml"
        config = Path(data_config) if data_config is not None else (default_config if default_config.is_file()
                                                                     else None)
        return cls(root, Path(splits) if splits is not None else root / "splits", dataset, config)

    def trajectory_names(self) -> list[str]:
        """The trajectory folders on disk (those with a traj_data.pkl), sorted."""
        return sorted(p.name for p in self.root.iterdir() if (p / "traj_data.pkl").is_file())

    def settings(self) -> dict:
        """The dataset's section of the data config ({} without one); DataConfigError when it cannot be picked."""
        return {} if self.data_config is None else read_data_config(self.data_config, self.dataset_name)

    def split_dir(self, split: str) -> Path:
        """The folder of ``split`` ("train" or "test"): ``<splits>/<split>``, which must hold traj_names.txt."""
        folder = self.splits / split
        if not (folder / "traj_names.txt").is_file():
            raise FileNotFoundError(f"no {split} split: {folder / 'traj_names.txt'} does not exist. "
                                    f"{self._splits_hint()}")
        return folder

    def _splits_hint(self) -> str:
        nested = [p.parent.parent.name for p in sorted(self.splits.glob("*/train/traj_names.txt"))]
        if nested:
            return (f"{self.splits} holds the splits of datasets {nested}: name one folder with --splits "
                    f"(data.splits), e.g. {self.splits / nested[0]}")
        return (f"--splits (data.splits) names the folder holding train/ and test/ (default <data>/splits); "
                f"make one with `nwm data splits {self.root}`")

    def open_split(self, split: str, *, split_dir=None, image_size: int = 64, preload: bool = False,
                   progress: bool = True) -> TrajectorySplit:
        """The ``split`` of this dataset (from ``split_dir`` instead of ``<splits>/<split>`` when given)."""
        return TrajectorySplit.open(self.root, split_dir if split_dir is not None else self.split_dir(split),
                                    dataset_name=self.dataset_name, data_config=self.data_config,
                                    image_size=image_size, preload=preload, progress=progress)

    def write_splits(self, test_fraction: float = 0.1, seed: int = 0, overwrite: bool = False) -> dict[str, int]:
        """Split the trajectories on disk at random into ``<splits>/{train,test}/traj_names.txt`` (as NoMaD's
        data_split.py does); returns the count of each. Existing split files are kept unless ``overwrite``."""
        if not 0 < test_fraction < 1:
            raise ValueError(f"the test fraction must be between 0 and 1, got {test_fraction}")
        existing = [self.splits / s / "traj_names.txt" for s in SPLITS if (self.splits / s / "traj_names.txt").exists()]
        if existing and not overwrite:
            raise FileExistsError(f"{existing[0]} exists; pass --overwrite to replace the splits")
        names = self.trajectory_names()
        if len(names) < 2:
            raise ValueError(f"{self.root} holds {len(names)} trajectories; a train and a test split need two")
        order = np.random.default_rng(seed).permutation(len(names))
        n_test = min(len(names) - 1, max(1, round(test_fraction * len(names))))
        chosen = {"test": sorted(names[i] for i in order[:n_test]), "train": sorted(names[i] for i in order[n_test:])}
        for split, split_names in chosen.items():
            (self.splits / split).mkdir(parents=True, exist_ok=True)
            write_traj_names(self.splits / split, split_names)
        return {split: len(split_names) for split, split_names in chosen.items()}
