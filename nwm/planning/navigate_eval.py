"""`nwm eval --navigate`: closed-loop navigation to far goals on held-out maps, measured by success
(:mod:`nwm.planning.navigate`; docs/planning.md, "Navigate to any goal").

Episodes: on each map of a world in turn, a start with clearance facing along the route (as NoMaD's robot starts
where its route was recorded) and a goal whose free-space path from it is ``min_path``-``max_path`` metres long,
facing along the path's last leg (the view a person arriving would see),
drawn from one seed, so every planner drives the same episodes. Per planner: success rate (the final position
within ``success_radius`` of the goal), SPL (success x shortest / max(driven, shortest)), collisions per episode,
driven path over the shortest, plans and seconds per plan; each planner's paired difference from NoMaD alone.
Worlds: the test maps are the held-out maps of ``data/embedded`` (dataset seed 0); the validation world's are
those of ``data/embedded-val`` (dataset seed 7), where every setting is chosen first.
"""
from __future__ import annotations

import json
import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from nwm.planning.navigate import PLANNERS, NavigationConfig, Navigator
from nwm.planning.navigation_rows import mean_se, paired_difference
from nwm.planning.route import Unreachable, distances_from, grid_of, nearest_free_cell, shortest_path
from nwm.worlds import make_map
from nwm.worlds.dataset import split_maps

WORLDS = {"test": 0, "validation": 7}   # world -> the dataset seed whose held-out maps it drives on
N_MAPS = 6
REFERENCE = "nomad"
METRICS = ("success", "spl", "collisions", "path_over_shortest", "final_error_m")


@dataclass
class NavigateSettings:
    world: str = "validation"
    n: int = 100
    planners: tuple = ("nomad", "nwm_rank", "oracle_wm_rank", "pose_oracle_rank")
    min_path: float = 4.0
    max_path: float = 12.0
    config: NavigationConfig = field(default_factory=NavigationConfig)
    seed: int = 0

    def __post_init__(self):
        if self.world not in WORLDS:
            raise ValueError(f"unknown world {self.world!r}; choose one of {sorted(WORLDS)}")
        unknown = [p for p in self.planners if p not in PLANNERS]
        if unknown:
            raise ValueError(f"unknown planners {unknown}; choose from {sorted(PLANNERS)}")
        if not 0 < self.min_path < self.max_path:
            raise ValueError(f"need 0 < min_path < max_path, got {self.min_path}, {self.max_path}")


@dataclass(frozen=True)
class EpisodeSpec:
    family: str
    map_seed: int
    start: tuple
    goal: tuple
    path_m: float


def sample_episodes(settings: NavigateSettings) -> list[EpisodeSpec]:
    """``settings.n`` episodes, round robin over the world's maps, each from its own generator."""
    maps = split_maps("test", N_MAPS, WORLDS[settings.world])
    return [_episode(*maps[i % len(maps)], np.random.default_rng([settings.seed, i]), settings)
            for i in range(settings.n)]


def _episode(family: str, map_seed: int, rng, settings: NavigateSettings) -> EpisodeSpec:
    world_map = make_map(family, map_seed)
    grid = grid_of(world_map)
    for _ in range(100):
        start = world_map.sample_free_poses(1, rng, clearance=0.6)[0]
        dist, _ = distances_from(grid, nearest_free_cell(grid, start))
        cells = np.argwhere((dist >= settings.min_path) & (dist <= settings.max_path))
        if not len(cells):
            continue
        goal_xy = grid.centre(cells[rng.integers(len(cells))])
        if not world_map.is_free(goal_xy[None], 0.6)[0]:
            continue
        try:
            path = shortest_path(world_map, start, goal_xy)
        except Unreachable:
            continue
        facing = math.atan2(*(path[1] - path[0])[::-1])   # the robot starts as the route was recorded: along it
        yaw = math.atan2(*(path[-1] - path[-2])[::-1])
        return EpisodeSpec(family, int(map_seed), (*map(float, start[:2]), facing), (*map(float, goal_xy), yaw),
                           float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()))
    raise RuntimeError(f"no start on {world_map.name} has a goal {settings.min_path}-{settings.max_path} m away")


# ------------------------------------------------------------------------------------------- running

_worker: Navigator | None = None


def _init_worker(make_navigator) -> None:
    import torch
    torch.set_num_threads(1)
    global _worker
    _worker = make_navigator()


def _run(job) -> dict:
    index, planner, spec = job
    ep = _worker.run(planner, make_map(spec.family, spec.map_seed), spec.start, spec.goal, episode=index)
    return {"index": index, "planner": planner, **ep.summary(_worker.config.success_radius)}


def run_episodes(make_navigator, specs: list[EpisodeSpec], planners, workers: int = 1, progress: bool = True):
    """Every (episode, planner) run, in ``workers`` processes, each with its own navigator
    (``make_navigator()``, one torch thread): {planner: [summary per episode]}."""
    from tqdm.auto import tqdm
    jobs = [(i, p, spec) for i, spec in enumerate(specs) for p in planners]
    out = {p: [None] * len(specs) for p in planners}
    if workers > 1:
        with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=(make_navigator,)) as pool:
            results = pool.map(_run, jobs)
            for r in tqdm(results, total=len(jobs), desc="navigate", disable=not progress):
                out[r["planner"]][r["index"]] = r
    else:
        _init_worker(make_navigator)
        for job in tqdm(jobs, desc="navigate", disable=not progress):
            r = _run(job)
            out[r["planner"]][r["index"]] = r
    return out


def planner_rows(runs: dict) -> dict:
    """Per planner: mean ± se of each metric, the paired difference from NoMaD alone, and time per plan."""
    rows = {}
    for planner, eps in runs.items():
        values = {m: np.array([float(e[m]) for e in eps]) for m in METRICS}
        row = {m: mean_se(v) for m, v in values.items()}
        row["seconds_per_plan"] = mean_se([e["seconds_per_plan"] for e in eps])
        row["plans_per_episode"] = mean_se([e["n_plans"] for e in eps])
        if REFERENCE in runs and planner != REFERENCE:
            ref = {m: np.array([float(e[m]) for e in runs[REFERENCE]]) for m in METRICS}
            row["vs_nomad"] = {m: paired_difference(values[m], ref[m]) for m in METRICS}
        rows[planner] = row
    return rows


def evaluate_navigate(make_navigator, settings: NavigateSettings, *, workers: int = 1, progress: bool = True) -> dict:
    specs = sample_episodes(settings)
    t0 = time.time()
    runs = run_episodes(make_navigator, specs, settings.planners, workers, progress)
    return {
        "protocol": "closed-loop navigation to far goals (docs/planning.md, Navigate to any goal)",
        "world": settings.world, "maps": [list(m) for m in split_maps("test", N_MAPS, WORLDS[settings.world])],
        "n": len(specs), "settings": {**asdict(settings), "planners": list(settings.planners)},
        "shortest_m": mean_se([s.path_m for s in specs]),
        "planners": planner_rows(runs),
        "episodes": [{**asdict(s), "runs": {p: runs[p][i] for p in settings.planners}} for i, s in enumerate(specs)],
        "seconds": time.time() - t0,
    }


def format_navigate_table(results: dict) -> str:
    pm = lambda r, k=1: f"{r['mean'] * k:6.1f} ± {r['se'] * k:4.1f}"
    pf = lambda r: f"{r['mean']:5.2f} ± {r['se']:.2f}"
    lines = [f"Closed-loop navigation, {results['world']} world: {results['n']} episodes, shortest path "
             f"{results['shortest_m']['mean']:.1f} m on average; success = ends within "
             f"{results['settings']['config']['success_radius']} m of the goal; vs NoMaD paired",
             f"  {'planner':<18} {'success %':>13} {'vs NoMaD (pts)':>15} {'SPL':>12} {'collisions':>12} "
             f"{'path/shortest':>13} {'s/plan':>7}"]
    for planner, r in results["planners"].items():
        vs = pm(r["vs_nomad"]["success"], 100) if "vs_nomad" in r else "-"
        lines.append(f"  {planner:<18} {pm(r['success'], 100):>13} {vs:>15} {pf(r['spl']):>12} "
                     f"{pf(r['collisions']):>12} {pf(r['path_over_shortest']):>13} "
                     f"{r['seconds_per_plan']['mean']:7.2f}")
    return "\n".join(lines)


def save(results: dict, out_dir, name: str = "navigate.json") -> Path:
    from nwm.fileio import atomic_write_bytes
    out = Path(out_dir) / name
    atomic_write_bytes(out, json.dumps(results, indent=1).encode())
    return out
