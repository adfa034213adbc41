"""Ranking policy samples with the world model (paper §"Ranking", Table 2: NWM + NoMaD x16 / x32).

Sample n trajectories from a policy, turn them into metric per-step actions, roll all of them out with
the world model in one batch, score each with the energy (Eq. 3, averaged over ``repeats`` rollouts)
and rank them; the lowest energy wins. Hard action rules are enforced on the samples by projection
(as the planners do); samples that enter a hard forbidden zone get +inf and rank last, and if every
sample does, the result says so and ``best`` is the least-violating one.

A policy is any callable ``policy(n, generator) -> tensor``: either metric waypoints (n, T, 2) in the
start frame (NoMaD's output times the dataset spacing; no yaw, so each step's yaw is the heading of its
displacement, :func:`~nwm.planning.constraints.waypoints_to_steps`) or metric per-step actions (n, T, 3).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch

from nwm.planning import constraints as C
from nwm.planning.energy import EnergyTerms, derive_seed, score_candidates

PAPER_SAMPLE_COUNTS = (16, 32)


@dataclass
class RankingResult:
    waypoints: torch.Tensor | None  # (n, T, 2) the policy's metric waypoints, if it gave waypoints
    steps: torch.Tensor             # (n, T, 3) metric per-step actions rolled out (projected)
    poses: torch.Tensor             # (n, T, 3) relative to the start
    world_poses: torch.Tensor       # (n, T, 3)
    energies: torch.Tensor          # (n,) mean over repeats; +inf = rejected by a hard constraint
    per_repeat: torch.Tensor        # (n, R)
    feasible: torch.Tensor          # (n,) bool
    violations: torch.Tensor        # (n,) violated (constraint, step) pairs
    order: torch.Tensor             # (n,) candidate indices, best first
    ranks: torch.Tensor             # (n,) rank of each candidate, 0 = best
    best: int                       # order[0]
    rollout: object                 # Rollout of all candidates (first repeat)
    terms: EnergyTerms              # of every rollout row (R*n,), repeat-major
    all_rejected: bool
    message: str
    seed: int

    def to_dict(self) -> dict:
        energies = [e if math.isfinite(e) else None for e in self.energies.tolist()]
        return {"steps": self.steps.tolist(), "poses": self.poses.tolist(), "world_poses": self.world_poses.tolist(),
                "energies": energies, "feasible": self.feasible.tolist(), "violations": self.violations.tolist(),
                "order": self.order.tolist(), "ranks": self.ranks.tolist(), "best": self.best,
                "all_rejected": self.all_rejected, "message": self.message, "seed": self.seed}


def rank_policy_samples(world_model, context: torch.Tensor, policy: Callable, energy, *, n: int = 16,
                        start_pose=(0.0, 0.0, 0.0), sampler=None, seed: int = 0, repeats: int = 1,
                        time_skip: int = 1, feedback: str = "latent",
                        on_progress: Callable[[str, int, int], None] | None = None) -> RankingResult:
    """Sample ``n`` trajectories from ``policy``, roll them out from ``context`` (ctx, C, h, w) latents
    in one batch, and rank them by ``energy``. ``start_pose`` is the last context frame's world pose.
    ``on_progress(stage, done, total)`` reports "sample", "rollout" (per step) and "score"."""
    if n < 1:
        raise ValueError(f"n must be at least 1 (the paper uses {PAPER_SAMPLE_COUNTS}), got {n}")
    report = on_progress or (lambda stage, done, total: None)
    report("sample", 0, 1)
    generator = torch.Generator().manual_seed(derive_seed(seed, 0))
    waypoints, steps = C.policy_steps(policy(n, generator), n)
    steps = C.project(steps, list(getattr(energy, "constraints", ())))
    report("sample", 1, 1)
    scores = score_candidates(world_model, context, steps, energy, start_pose=start_pose, sampler=sampler,
                              seed=derive_seed(seed, 1), repeats=repeats, time_skip=time_skip, feedback=feedback,
                              on_step=lambda i, total: report("rollout", i, total))
    order = scores.order()
    ranks = torch.empty_like(order)
    ranks[order] = torch.arange(n)
    all_rejected = not bool(scores.feasible.any())
    message = (f"all {n} samples violate a hard constraint; the best shown is the least-violating one"
               if all_rejected else "")
    report("score", 1, 1)
    return RankingResult(waypoints, scores.steps, scores.poses, scores.world_poses, scores.energies,
                         scores.per_repeat, scores.feasible, scores.counts, order, ranks, int(order[0]),
                         scores.rollout, scores.terms, all_rejected,
                         message, seed)
