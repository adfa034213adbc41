"""Provenance of a results JSON: which weights (sha256), which code (git commit, dirty or not), which world
(dataset folder, its dataset seed and map seeds, validation or test), which command, torch and machine."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import torch

from nwm.checkpoints import REPO_ROOT, sha256
from nwm.precision import machine_json

SHIPPED_DATASET_SEED = 0  # `nwm world make`'s default: the shipped model's training and test maps


def file_digests(path) -> dict:
    """{'path', 'sha256', 'bytes'} of a weight file; a folder of weights (an SD-VAE) digests every file in it."""
    path = Path(path)
    if path.is_dir():
        return {"path": str(path), "files": {str(f.relative_to(path)): file_digests(f)
                                             for f in sorted(path.rglob("*")) if f.is_file()}}
    return {"path": str(path), "sha256": sha256(path), "bytes": path.stat().st_size}


def git_state(repo=REPO_ROOT) -> dict | None:
    """{'commit', 'dirty'} of the checkout the code runs from; None outside a git checkout."""
    def git(*args):
        return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=30,
                              check=True).stdout
    try:
        return {"commit": git("rev-parse", "HEAD").strip(), "dirty": bool(git("status", "--porcelain").strip())}
    except (OSError, subprocess.SubprocessError):
        return None


def world_of(dataset_dir) -> dict:
    """Which world a dataset folder is: its map seeds per split and the dataset seed they came from (from its
    data_config, where `nwm world make` records them), and whether its test maps are the shipped model's test
    maps (dataset seed 0) or a validation world (any other seed). Unknown fields are None."""
    from nwm.data.trajectory_folder import read_data_config
    from nwm.worlds.dataset import SPLITS, _SEEDS_PER_DATASET_SEED
    out = {"path": str(dataset_dir), "dataset_seed": None, "map_seeds": None, "world": None}
    try:
        maps = read_data_config(Path(dataset_dir) / "data_config.yaml").get("maps") or {}
        seeds = {split: [int(name.rsplit("_", 1)[1]) for name in names] for split, names in maps.items()}
    except (OSError, ValueError, KeyError, IndexError, AttributeError):
        return out
    dataset_seeds = {(s - SPLITS[split].start) // _SEEDS_PER_DATASET_SEED
                     for split, values in seeds.items() if split in SPLITS for s in values}
    out["map_seeds"] = seeds
    if len(dataset_seeds) == 1:
        out["dataset_seed"] = dataset_seeds.pop()
        if seeds.get("test"):
            out["world"] = "test" if out["dataset_seed"] == SHIPPED_DATASET_SEED else "validation"
    return out


def provenance(weights: dict, dataset_dir, mean_frame_dataset=None) -> dict:
    """The ``provenance`` key of an eval JSON; ``weights`` maps a role (world_model, autoencoder, policy) to
    the file (or folder) scored."""
    return {"weights": {role: file_digests(path) for role, path in weights.items() if path is not None},
            "git": git_state(), "dataset": world_of(dataset_dir),
            "mean_frame_dataset": str(mean_frame_dataset or dataset_dir),
            "command": list(sys.argv), "torch": torch.__version__, "machine": machine_json()}
