"""`nwm world make` and `nwm world preview`: the embedded world's dataset commands.

The `nwm` CLI calls ``add_world_commands(subparsers)``; each subcommand sets ``func`` to a function
of the parsed arguments that returns an exit status.
"""
from __future__ import annotations

import argparse
import json
import time

from nwm.worlds.maps import FAMILIES
from nwm.worlds.render import DATASET_SUPERSAMPLE


def add_world_commands(subparsers) -> None:
    """Add `world make` and `world preview` to an argparse subparsers object."""
    world = subparsers.add_parser("world", help="make and preview datasets of the embedded procedural world")
    commands = world.add_subparsers(dest="world_command", required=True)

    make = commands.add_parser(
        "make", help="render a trajectory-folder dataset (frames, traj_data.pkl, splits, maps)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    make.add_argument("--out", required=True, help="output dataset folder")
    make.add_argument("--families", nargs="+", choices=FAMILIES, default=list(FAMILIES),
                      help="map families, used in turn")
    make.add_argument("--maps", type=int, default=24, help="number of train-seed maps (train split)")
    make.add_argument("--test-maps", type=int, default=6, help="number of held-out-seed maps (test split)")
    make.add_argument("--trajectories", type=int, default=20, help="trajectories per map")
    make.add_argument("--steps", type=int, default=100, help="frames per trajectory (4 Hz)")
    make.add_argument("--size", type=int, default=64, help="image size in pixels (square)")
    make.add_argument("--supersample", type=int, default=DATASET_SUPERSAMPLE, help="anti-aliasing factor (1 = off)")
    make.add_argument("--seed", type=int, default=0, help="dataset seed (picks map seeds and trajectories)")
    make.add_argument("--split", choices=("train", "test", "both"), default="both",
                      help="which splits to write")
    make.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    make.set_defaults(func=run_world_make)

    preview = commands.add_parser("preview", help="write a PNG contact sheet of a world dataset")
    preview.add_argument("dataset_dir", help="a dataset folder made by `nwm world make`")
    preview.add_argument("--out", required=True, help="output PNG path")
    preview.add_argument("--rows", type=int, default=6, help="number of trajectories (one per map) shown")
    preview.set_defaults(func=run_world_preview)


def run_world_make(args) -> int:
    from nwm.worlds.dataset import make_dataset
    start = time.perf_counter()
    summary = make_dataset(args.out, families=args.families, n_maps=args.maps, n_test_maps=args.test_maps,
                           trajectories_per_map=args.trajectories, steps=args.steps, image_size=args.size,
                           seed=args.seed, split=args.split, supersample=args.supersample,
                           progress=not args.no_progress)
    summary["seconds"] = round(time.perf_counter() - start, 1)
    print(json.dumps(summary))
    return 0


def run_world_preview(args) -> int:
    from nwm.worlds.preview import preview
    print(preview(args.dataset_dir, args.out, n_rows=args.rows))
    return 0
