"""Planning problems on the embedded world (`nwm plan`, `nwm rank`) and the figures that show their answers.

A problem is a map, four context frames ending at a start pose, and a goal frame seen from a goal pose,
all rendered by the world's oracle (or read from a dataset example, with the recorded path to the goal).
Planners see only the frames; the poses are there to draw the map and to say how close a plan came.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from nwm.data.transforms import images_to_tensor, tensor_to_images
from nwm.fileio import atomic_write_bytes
from nwm.worlds import DATASET_SUPERSAMPLE, ROBOT_RADIUS, WorldMap, approach_poses, explore, make_map, render
from nwm.worlds.preview import draw_map

TILE = 128   # pixels per frame in the figures
MAP_SIZE = 256
PATH_RGB = {"plan": (255, 230, 0), "truth": (20, 20, 20)}


@dataclass
class PlanningProblem:
    world_map: WorldMap
    context_images: torch.Tensor   # (ctx, 3, H, W) in [-1, 1], oldest first
    goal_image: torch.Tensor       # (3, H, W) in [-1, 1]
    start_pose: np.ndarray         # (3,) world pose of the last context frame
    goal_pose: np.ndarray          # (3,) world pose the goal frame was seen from
    truth: np.ndarray | None       # (T, 3) recorded world poses up to the goal (dataset examples)
    label: str


def _render(world_map, poses, image_size) -> torch.Tensor:
    return images_to_tensor(render(world_map, np.asarray(poses).reshape(-1, 3), size=image_size, supersample=DATASET_SUPERSAMPLE))


def problem_on_map(family: str, seed: int, *, start=None, goal=None, context_size: int = 4, goal_offset: int = 8,
                   image_size: int = 64, spacing: float = 0.25, rng_seed: int = 0) -> PlanningProblem:
    """A problem on ``make_map(family, seed)``. ``start`` (x, y, yaw) defaults to a random free pose; the
    context is the robot driving straight to it at one spacing per frame (standing still at the start if
    that approach would cross a wall). ``goal`` defaults to where the exploration policy drives from the
    start in ``goal_offset`` frames, so it is reachable."""
    world_map = make_map(family, seed)
    rng = np.random.default_rng(rng_seed)
    start = (world_map.sample_free_poses(1, rng, clearance=ROBOT_RADIUS + 0.3)[0] if start is None
             else np.asarray(start, np.float64))
    if start.shape != (3,) or not bool(world_map.is_free(start[None, :2], ROBOT_RADIUS)[0]):
        raise ValueError(f"the start pose {start.tolist()} must be (x, y, yaw) at least {ROBOT_RADIUS} m from "
                         f"walls on {world_map.name} (bounds {world_map.bounds})")
    approach = approach_poses(world_map, start, context_size, spacing)
    goal = explore(world_map, 1, goal_offset + 1, rng, start_poses=start)[0, -1] if goal is None \
        else np.asarray(goal, np.float64)
    return PlanningProblem(world_map, _render(world_map, approach, image_size), _render(world_map, goal, image_size)[0],
                           start, goal, None, f"{world_map.name} start {np.round(start, 2).tolist()}")


def problem_from_dataset(dataset_dir, index: int, *, context_size: int = 4, goal_offset: int = 8,
                         image_size: int = 64, n: int = 100) -> PlanningProblem:
    """Example ``index`` of the navigation evaluation set (the ``n`` least forward-predictable examples,
    :class:`~nwm.planning.navigation_set.PlanningEvalDataset`) of a world dataset's test split."""
    from nwm.data.datasets import TrajectorySplit
    from nwm.planning.navigation_set import PlanningEvalDataset
    from nwm.worlds import map_for_trajectory
    root = Path(dataset_dir)
    split = TrajectorySplit.open(root, root / "splits" / "test", data_config=root / "data_config.yaml",
                                 image_size=image_size, preload=False)
    dataset = PlanningEvalDataset(split, goal_offset=goal_offset, context_size=context_size, n=n)
    if not 0 <= index < len(dataset):
        raise ValueError(f"example {index} is out of range: {root} has {len(dataset)} navigation examples")
    item = dataset[index]
    poses = item["target_poses"].numpy()
    return PlanningProblem(map_for_trajectory(root, item["traj_name"]), item["context"], item["goal"],
                           item["context_poses"][-1].numpy(), poses[-1], poses,
                           f"{item['traj_name']} frame {item['curr_time']}")


# ---------------------------------------------------------------------------------------- figures

def _tile(image: torch.Tensor | np.ndarray, caption: str) -> np.ndarray:
    img = tensor_to_images(image[None])[0] if isinstance(image, torch.Tensor) else image
    img = cv2.resize(np.ascontiguousarray(img), (TILE, TILE), interpolation=cv2.INTER_NEAREST)
    cv2.putText(img, caption, (3, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def _with_start(problem: PlanningProblem, world_poses: np.ndarray) -> np.ndarray:
    return np.concatenate([problem.start_pose[None], world_poses], 0)  # polylines from the start


def _figure(map_image: np.ndarray, tiles: list[np.ndarray], title: str) -> np.ndarray:
    grid = np.concatenate([np.concatenate(tiles[:2], 1), np.concatenate(tiles[2:4], 1)], 0)
    figure = np.concatenate([map_image, grid], 1)
    cv2.putText(figure, title, (4, MAP_SIZE - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (255, 255, 255), 1, cv2.LINE_AA)
    return figure


def plan_figure(problem: PlanningProblem, plan_world_poses: np.ndarray, imagined_final: torch.Tensor,
                image_size: int = 64) -> np.ndarray:
    """Map (plan in yellow, recorded path in black, start and goal arrows) beside: last context frame, goal,
    the world model's imagined final frame, and the oracle's view at the plan's final pose."""
    paths = ([] if problem.truth is None else [_with_start(problem, problem.truth)]) + \
        [_with_start(problem, plan_world_poses)]  # the plan last, on top
    colours = [PATH_RGB["truth"]] * (len(paths) - 1) + [PATH_RGB["plan"]]
    map_image = draw_map(problem.world_map, MAP_SIZE, paths, marks=[problem.start_pose, problem.goal_pose],
                         colours=colours)
    oracle = render(problem.world_map, plan_world_poses[-1:], size=image_size, supersample=DATASET_SUPERSAMPLE)[0]
    tiles = [_tile(problem.context_images[-1], "start"), _tile(problem.goal_image, "goal"),
             _tile(imagined_final, "imagined final"), _tile(oracle, "truth at plan's end")]
    return _figure(map_image, tiles, problem.label)


REJECTED_RGB = (150, 150, 150)


def energy_colours(energies, feasible=None) -> list[tuple[int, int, int]]:
    """RGB per candidate, linear in energy from the lowest (green) to the highest (red) kept one; a rejected
    candidate (energy +inf or None, or ``feasible`` False) grey. The one scale of the CLI figures, the viser
    fan and the page's bars and minimap."""
    e = np.array([np.inf if v is None else float(v) for v in energies], dtype=np.float64)
    kept = np.isfinite(e) & (np.ones(len(e), bool) if feasible is None else np.asarray(feasible, bool))
    lo, hi = (e[kept].min(), e[kept].max()) if kept.any() else (0.0, 0.0)
    u = np.clip((e - lo) / (hi - lo), 0.0, 1.0) if hi > lo else np.zeros(len(e))
    return [(int(40 + 215 * t), int(200 - 160 * t), 60) if k else REJECTED_RGB for t, k in zip(u, kept)]


def rank_figure(problem: PlanningProblem, world_poses: torch.Tensor, energies: torch.Tensor,
                imagined_finals: torch.Tensor) -> np.ndarray:
    """The sample fan on the map coloured by energy (best drawn on top), beside: last context frame, goal,
    and the imagined final frames of the best and the worst sample."""
    colours = energy_colours(energies)
    order = torch.argsort(energies.double(), descending=True).tolist()
    paths = [_with_start(problem, world_poses[i].numpy()) for i in order]  # worst first, best last (on top)
    map_image = draw_map(problem.world_map, MAP_SIZE, paths, marks=[problem.start_pose, problem.goal_pose],
                         colours=[colours[i] for i in order])
    tiles = [_tile(problem.context_images[-1], "start"), _tile(problem.goal_image, "goal"),
             _tile(imagined_finals[order[-1]], "best imagined"), _tile(imagined_finals[order[0]], "worst imagined")]
    return _figure(map_image, tiles, f"{problem.label}: {len(order)} samples, green = low energy")


def write_png(path, image: np.ndarray) -> Path:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise IOError(f"could not encode {path}")
    atomic_write_bytes(Path(path), buf.tobytes())
    return Path(path)
