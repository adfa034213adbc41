"""Closed-loop navigation to a far goal: NoMaD's deployment loop (docs/navigation.md) with its "take sample 0"
step replaced by a planner.

A route of goal images leads from the start to the goal (:mod:`nwm.planning.route`, as NoMaD's topological map).
At each plan step the robot, which sees only its last frames and knows its own motion:
1. localises on the route (``Navigator.localise``): the closest node in a window around the last one, by odometry
   (the default; docs/navigation.md says why), by the latent distance of its last frame to the nodes' images, or
   by NoMaD's temporal-distance head, as deployed; the subgoal is the next node;
2. plans toward the subgoal's image: NoMaD alone (its first sample, as deployed), or NoMaD's samples ranked by
   the world model's energy (``rank``), or CEM in NoMaD's latent space (``cem``); with the world model, the
   oracle world model (the true views) or the pose oracle (the true distance to the subgoal's pose);
3. executes the plan's first ``execute`` steps in the world (:func:`nwm.worlds.physics.move_along`: walls stop
   or slide it, a collision is counted), sees the true frames where it ended, and plans again.
It stops when it believes it has arrived (the closest node is the goal's, and near: ``Navigator.arrived``) or
when the step budget is spent; it succeeded when it ended within ``success_radius`` of the goal.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Optional

import numpy as np
import torch

from nwm.data import actions as A
from nwm.data.transforms import images_to_tensor, tensor_to_images
from nwm.planning import constraints as C
from nwm.planning.cem import CEMConfig, plan_cem
from nwm.planning.energy import Energy, derive_seed
from nwm.planning.oracle import OracleWorldModel
from nwm.planning.ranking import rank_policy_samples
from nwm.planning.route import Route, make_route
from nwm.worlds import DATASET_SUPERSAMPLE, WorldMap, approach_poses, render
from nwm.worlds.physics import move_along

PLANNERS = {  # key: (what rolls the candidates out, how they are searched)
    "nomad": (None, "first"),
    "nwm_rank": ("nwm", "rank"),
    "nwm_cem": ("nwm", "cem"),
    "oracle_wm_rank": ("oracle_wm", "rank"),
    "pose_oracle_rank": ("pose_oracle", "rank"),
}
LOCALISERS = ("odometry", "latent", "distance_head")
ARRIVAL_FRACTION = 0.75
PLAN_TIME_SKIP = 8   # one prediction per candidate: the shipped planners' time skip (docs/planning.md)


@dataclass
class NavigationConfig:
    route_spacing: float = 1.0       # metres between route nodes (NoMaD's topological maps: one image a second)
    radius: int = 4                  # the localisation window: nodes ahead of the last closest one ...
    back: int = 4                    # ... and behind it (NoMaD's window is radius either side)
    localise: str = "odometry"       # how the robot finds itself on the route (Navigator.localise)
    close_threshold: float = 3.0     # distance_head: frames; a node nearer than this hands the subgoal on
    execute: int = 2                 # steps of each plan executed before planning again
    budget_factor: float = 2.0       # step budget: this x the shortest path in frames, plus 8
    success_radius: float = 1.0      # metres from the goal at the end
    n_samples: int = 16              # NoMaD's samples ranked (NoMaD alone takes the first of its 8, as deployed)
    cem: dict = field(default_factory=lambda: {"n_candidates": 32, "topk": 5, "iterations": 2, "repeats": 1,
                                               "parameterisation": "policy_noise", "first": "policy"})
    seed: int = 0

    def __post_init__(self):
        if self.localise not in LOCALISERS:
            raise ValueError(f"unknown localiser {self.localise!r}; choose one of {LOCALISERS}")
        if self.route_spacing <= 0 or self.radius < 1 or self.execute < 1 or self.budget_factor <= 0:
            raise ValueError("route_spacing and budget_factor must be positive, radius and execute at least 1; got "
                             f"{self.route_spacing}, {self.budget_factor}, {self.radius}, {self.execute}")

    def budget(self, route: Route, spacing: float) -> int:
        return int(np.ceil(self.budget_factor * route.length / spacing)) + 8


@dataclass
class PlanStep:
    """One plan: where the robot stood, the nodes it localised to, the plan's world poses (T, 3) and the
    executed ones, and their collisions; ``imagined`` the frame the planner expected at the plan's end (None for
    NoMaD alone, which imagines nothing) and ``seen`` the true frame where the executed steps ended, uint8 HxWx3."""
    at: list
    closest: int
    subgoal: int
    distance_frames: float
    plan: list
    executed: list
    collided: list
    seconds: float
    imagined: Optional[np.ndarray] = field(default=None, repr=False)
    seen: Optional[np.ndarray] = field(default=None, repr=False)

    def to_dict(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k not in ("imagined", "seen")}


@dataclass
class Episode:
    """A closed-loop run: ``poses`` (S+1, 3) the start and every executed step's pose, ``bumped`` per step."""
    planner: str
    start: list
    goal: list
    route: list
    shortest_m: float
    poses: list = field(default_factory=list)
    bumped: list = field(default_factory=list)    # per executed step: it met a wall
    plans: list = field(default_factory=list)
    arrived: bool = False            # the robot believed it had arrived (else the budget ran out)
    budget: int = 0

    @property
    def final_error_m(self) -> float:
        return float(np.linalg.norm(np.subtract(self.poses[-1][:2], self.goal[:2])))

    @property
    def path_m(self) -> float:
        xy = np.asarray(self.poses)[:, :2]
        return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())

    def summary(self, success_radius: float) -> dict:
        success = self.final_error_m <= success_radius
        spl = success * self.shortest_m / max(self.path_m, self.shortest_m)
        seconds = [p.seconds for p in self.plans]
        return {"success": bool(success), "spl": float(spl), "final_error_m": self.final_error_m,
                "collisions": int(np.sum(self.bumped)), "steps": len(self.bumped), "n_plans": len(self.plans),
                "path_m": self.path_m,
                "path_over_shortest": self.path_m / max(self.shortest_m, 1e-9), "arrived": self.arrived,
                "seconds_per_plan": float(np.mean(seconds)) if seconds else 0.0}

    def to_dict(self, success_radius: float) -> dict:
        return {**{k: v for k, v in asdict(self).items() if k != "plans"},
                "plans": [p.to_dict() for p in self.plans], **self.summary(success_radius)}


class Navigator:
    """What every episode shares: the world model, NoMaD (its samples and its distance head), the sampler."""

    def __init__(self, world_model, policy_source, config: Optional[NavigationConfig] = None, sampler=None):
        if not hasattr(policy_source, "model"):
            raise ValueError(f"navigation localises with NoMaD's temporal-distance head; {policy_source.name} has "
                             "none (train one with `nwm train policy configs/embedded_nomad.yaml`)")
        self.wm, self.policy = world_model, policy_source
        self.config = config or NavigationConfig()
        self.sampler = sampler or world_model.sampler()
        self.frames = max(world_model.context_size, policy_source.model.context_size + 1)
        self.image_size = world_model.autoencoder.image_size

    # ----------------------------------------------------------------------------------- the world's side
    def views(self, world_map: WorldMap, poses) -> torch.Tensor:
        poses = np.asarray(poses, np.float64).reshape(-1, 3)
        return images_to_tensor(render(world_map, poses, size=self.image_size, supersample=DATASET_SUPERSAMPLE))

    # ----------------------------------------------------------------------------------- the robot's side
    @torch.no_grad()
    def localise(self, frames: torch.Tensor, nodes: torch.Tensor, node_latents: torch.Tensor, route: Route,
                 odometry: np.ndarray, closest: int) -> tuple[int, int, float]:
        """(closest node, subgoal node, how near the closest is) in the window around ``closest``: by NoMaD's
        temporal-distance head (frames to the node; the subgoal moves on under ``close_threshold``), by the
        latent distance of the last frame to each node's, or by odometry (the robot's own measured motion from
        the start, against the route's node poses: metres); for the last two the subgoal is the next node."""
        last = len(nodes) - 1
        lo, hi = max(0, closest - self.config.back), min(closest + self.config.radius, last)
        if self.config.localise == "odometry":
            d = np.linalg.norm(route.nodes[lo:hi + 1, :2] - odometry[:2], axis=1)
            k = int(np.argmin(d))
            return lo + k, min(lo + k + 1, last), float(d[k])
        if self.config.localise == "latent":
            here = self.wm.encode(frames[-1:])
            d = ((node_latents[lo:hi + 1] - here) ** 2).flatten(1).mean(1)
            k = int(torch.argmin(d))
            return lo + k, min(lo + k + 1, last), float(d[k])
        window = nodes[lo:hi + 1]
        context = frames[-(self.policy.model.context_size + 1):][None].expand(len(window), -1, -1, -1, -1)
        d = self.policy.model.distance(context, window).float()
        k = int(torch.argmin(d))
        near = bool(d[k] < self.config.close_threshold)
        return lo + k, min(lo + k + int(near), last), float(d[k])

    def arrived(self, closest: int, nearness: float, last: int) -> bool:
        """Whether the robot believes it is at the goal: the goal's node is the closest (and, by the distance
        head, nearer than the threshold)."""
        if self.config.localise == "odometry":   # well inside the success radius: a stop there counts
            return closest == last and nearness < ARRIVAL_FRACTION * self.config.success_radius
        return closest == last and (self.config.localise == "latent" or nearness < self.config.close_threshold)

    def plan(self, planner: str, world_map: WorldMap, frames: torch.Tensor, pose: np.ndarray, subgoal_image,
             subgoal_pose, seed: int) -> tuple[torch.Tensor, Optional[torch.Tensor]]:
        """(T, 3) metric per-step actions from ``pose`` toward the subgoal, by ``planner`` (``PLANNERS``), and the
        frame (3, H, W) in [-1, 1] its world model expected at the plan's end (None for NoMaD alone)."""
        backend, search = PLANNERS[planner]
        policy = self.policy(frames[None], subgoal_image[None])
        if search == "first":   # NoMaD as deployed: 8 samples, the first taken
            _, steps = C.policy_steps(policy(8, torch.Generator().manual_seed(seed)), 8)
            return steps[0], None
        model = self.wm if backend == "nwm" else OracleWorldModel(self.wm, world_map, pose)
        energy = (Energy.pose_target(subgoal_pose) if backend == "pose_oracle"
                  else Energy(model, goal_image=subgoal_image))
        context = self.wm.encode(frames[-self.wm.context_size:])
        if search == "rank":
            pool = rank_policy_samples(model, context, policy, energy, n=self.config.n_samples, start_pose=pose,
                                       sampler=self.sampler, seed=seed, time_skip=PLAN_TIME_SKIP)
            return pool.steps[pool.best], self._last_frame(pool.rollout, pool.best)
        cem = CEMConfig(**{**self.config.cem, "horizon": self.policy.horizon, "time_skip": PLAN_TIME_SKIP})
        result = plan_cem(model, context, energy, cem, start_pose=pose, sampler=self.sampler, seed=seed,
                          policy=policy)
        return result.steps, self._last_frame(result.rollout, 0)

    @torch.no_grad()
    def _last_frame(self, rollout, row: int) -> torch.Tensor:
        return self.wm.decode(rollout.latents[row, -1:])[0]

    def run(self, planner: str, world_map: WorldMap, start, goal, *, episode: int = 0, route: Optional[Route] = None,
            on_plan: Optional[Callable[[Episode, PlanStep], None]] = None) -> Episode:
        """One closed-loop episode from ``start`` to ``goal`` (x, y, yaw) on ``world_map`` with ``planner``.
        ``on_plan(episode, step)`` is told after each plan is executed (raise in it to cancel)."""
        if planner not in PLANNERS:
            raise ValueError(f"unknown planner {planner!r}; choose one of {sorted(PLANNERS)}")
        cfg, spacing = self.config, float(self.wm.spacing)
        start, goal = np.asarray(start, np.float64), np.asarray(goal, np.float64)
        route = route or make_route(world_map, start, goal, cfg.route_spacing)
        nodes = self.views(world_map, route.nodes)
        node_latents = self.wm.encode(nodes) if cfg.localise == "latent" else None   # only that localiser reads them
        history = list(approach_poses(world_map, start, self.frames, spacing))
        frames = self.views(world_map, history)
        ep = Episode(planner, start.tolist(), goal.tolist(), route.nodes.tolist(), route.length, [start.tolist()],
                     budget=cfg.budget(route, spacing))
        closest, pose = 0, start
        while len(ep.bumped) < ep.budget:
            t0 = time.perf_counter()
            closest, subgoal, d = self.localise(frames, nodes, node_latents, route, pose, closest)
            if self.arrived(closest, d, len(nodes) - 1):
                ep.arrived = True
                break
            steps, imagined = self.plan(planner, world_map, frames, pose, nodes[subgoal], route.nodes[subgoal],
                                        derive_seed(cfg.seed, episode, len(ep.plans)))
            targets = A.integrate(torch.as_tensor(pose), steps.double()).numpy()
            n, at = min(cfg.execute, ep.budget - len(ep.bumped)), pose.tolist()
            moved, collided = move_along(world_map, pose, targets[:n])
            pose = moved[-1]
            seen = self.views(world_map, moved)
            frames = torch.cat([frames, seen])[-self.frames:]
            ep.poses += moved.tolist()
            ep.bumped += [bool(c) for c in collided]
            ep.plans.append(PlanStep(at, closest, subgoal, d, targets.tolist(), moved.tolist(),
                                     [bool(c) for c in collided], time.perf_counter() - t0,
                                     None if imagined is None else tensor_to_images(imagined[None])[0],
                                     tensor_to_images(seen[-1:])[0]))
            if on_plan is not None:
                on_plan(ep, ep.plans[-1])
        return ep
