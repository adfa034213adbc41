"""The planning energy, the paper's Eq. 3, and its expectation over rollouts (Eq. 4).

    E(s_0, a_0..a_{T-1}, s_T) = -S(s_T, s*) + sum_t 1(a_t not in A_valid) + sum_t 1(s_t not in S_safe)

- S is a similarity of the last predicted state and the goal, pluggable by name (``SIMILARITIES``):
  "latent" (negative MSE in the autoencoder's latent space; no decoding, the cheapest), "latent_shift" (the
  same at the best small horizontal shift: tolerant of a slight turn), "ssim" and
  "psnr" (on decoded pixels, via ``nwm.metrics.image``), "lpips" (negative LPIPS-Alex, the official
  planning cost, when its weights file is present), "goal_distance" (minus the metres between the two views that a
  learned :mod:`nwm.models.goal_distance` reads off their latents, when trained and shipped). Higher S = more similar.
- The constraint sums come from :mod:`nwm.planning.constraints`: soft constraints add weight x
  violating steps, hard ones +inf (hard action rules are projected before a rollout, so they only
  ever add 0 to a planner's candidates).
- Optionally a predicate on the predicted frames: ``frame_predicate(frames (B, T, 3, H, W) in [-1, 1])
  -> (B, T) bool``, True where a frame is unsafe (e.g. "a wall fills the view"); hard (+inf) or soft
  (``predicate_weight`` per flagged frame). It needs every frame decoded, so it costs a decode per step.
- Looking around (``look_around``, yaw offsets in rad): S of a candidate is its best over views imagined from its
  final position turned by each offset (the last step's yaw changed, so the position stays). A view's similarity
  to the goal image mixes where the robot stands with where it faces; the navigation metrics score where it
  stands, and the best turned view separates the two (docs/planning-validation.md, Looking around). ``score_candidates``
  rolls each candidate out once per offset, with the same noise.
- Instead of -S, a ``goal_term(rollout, steps, world_poses) -> (B,)`` may be given: any analytic
  objective, e.g. :meth:`Energy.pose_target` (distance of the final pose to a target pose), which
  plans with the embedded world's ground truth and tests a planner independently of image quality.

The goal is an image (3, H, W) in [-1, 1] or a latent (C, h, w) (or either with a batch of 1); the other form is made with the
world model when the similarity needs it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from nwm.checkpoints import SHIPPED_DIR
from nwm.data import actions as A
from nwm.planning import constraints as C
from nwm.world_model import Rollout

# ----------------------------------------------------------------------------------- similarities


@dataclass(frozen=True)
class Similarity:
    """``fn(pred, goal) -> (N,)``, higher = more similar; ``space`` says what it compares:
    "latent" (N, C, h, w) latents or "pixels" (N, 3, H, W) images in [-1, 1]. ``goal`` has batch 1."""

    name: str
    space: str
    fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]

    def __call__(self, pred: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return self.fn(pred, goal)


def _latent_similarity() -> Similarity:
    return Similarity("latent", "latent", lambda p, g: -(p.float() - g.float()).pow(2).flatten(1).mean(1))


def _latent_shift_similarity(max_shift: int = 4) -> Similarity:
    """Minus the latent MSE at the best horizontal shift of the prediction against the goal, by up to
    ``max_shift`` latent columns (the overlap compared): a turn moves the view sideways, so a candidate that
    stands at the goal facing a little away still matches it. The cheap form of looking around (no extra
    rollouts), measured on true and imagined views in docs/planning-validation.md (Which similarity)."""
    if max_shift < 0:
        raise ValueError(f"max_shift must be non-negative, got {max_shift}")

    def similarity(pred, goal):
        pred, goal = pred.float(), goal.float().expand_as(pred)
        width = pred.shape[-1]
        if max_shift >= width:
            raise ValueError(f"max_shift {max_shift} leaves no overlap of {width} latent columns")
        per_shift = [(pred[..., max(s, 0):width + min(s, 0)] - goal[..., max(-s, 0):width + min(-s, 0)])
                     .pow(2).flatten(1).mean(1) for s in range(-max_shift, max_shift + 1)]
        return -torch.stack(per_shift).min(0).values

    return Similarity("latent_shift", "latent", similarity)


def _ssim_similarity() -> Similarity:
    from nwm.metrics.image import ssim
    return Similarity("ssim", "pixels", lambda p, g: ssim(p, g.expand_as(p)))


def _psnr_similarity() -> Similarity:
    from nwm.metrics.image import capped_psnr
    return Similarity("psnr", "pixels", lambda p, g: capped_psnr(p, g.expand_as(p)))


def _perceptual_similarity(name: str, **kwargs) -> Similarity:
    """Minus a perceptual distance of ``nwm.metrics.perceptual`` (its files must be here)."""
    from nwm.metrics.perceptual import LOADERS
    try:
        distance = LOADERS[name](**kwargs)
    except (FileNotFoundError, ImportError) as e:
        raise type(e)(f"the {name!r} similarity: {e} Or use 'psnr', 'ssim' or 'latent'.") from None
    return Similarity(name, "pixels", lambda p, g: -distance(p, g))


GOAL_DISTANCE_WEIGHTS = SHIPPED_DIR / "embedded-ti" / "goal_distance.pt"  # where ``nwm ship-goal-distance`` puts it


def _goal_distance_similarity(weights=None) -> Similarity:
    """Minus the metres a learned :class:`~nwm.models.goal_distance.GoalDistance` reads between a predicted
    latent and the goal's: a pose-aware energy where pixel similarities are drawn to look-alikes."""
    from nwm.checkpoints import load_goal_distance
    path = Path(weights) if weights is not None else GOAL_DISTANCE_WEIGHTS
    if not path.is_file():
        raise FileNotFoundError(f"the 'goal_distance' similarity needs its weights at {path} "
                                "(nwm train goal-distance, then nwm ship-goal-distance). Or use 'latent' or 'psnr'.")
    model, _ = load_goal_distance(path)
    expected = (model.latent_channels, model.latent_size, model.latent_size)

    def similarity(pred, goal):
        if tuple(pred.shape[1:]) != expected:
            raise ValueError(f"the goal distance at {path} reads latents {expected}, got {tuple(pred.shape[1:])}: "
                             "it was trained on another autoencoder's latents")
        return -model.distance(pred, goal)

    return Similarity("goal_distance", "latent", similarity)


def _lpips_similarity(weights=None) -> Similarity:
    return _perceptual_similarity("lpips", weights=weights)


def _dreamsim_similarity(cache_dir=None) -> Similarity:
    return _perceptual_similarity("dreamsim", cache_dir=cache_dir)


# The default, chosen on the validation world (`nwm eval --planning --compare-similarities --data
# data/embedded-val --plan-time-skip 8 --planning-n 30`: one pool of 32 NoMaD samples per example scored by each
# similarity, the sample nearest the goal by final position wins): latent 4.63 vs PSNR 4.77, SSIM 4.95 spacing
# units (pool mean 5.23; docs/results/validation_similarities_skip8.json). The three are within one standard
# error; latent is also the cheapest (no decode). On the test maps PSNR had come first (similarities_skip8.json).
DEFAULT_SIMILARITY = "latent"

SIMILARITIES: dict[str, Callable[..., Similarity]] = {
    "latent": _latent_similarity, "latent_shift": _latent_shift_similarity, "ssim": _ssim_similarity,
    "psnr": _psnr_similarity, "lpips": _lpips_similarity, "dreamsim": _dreamsim_similarity,
    "goal_distance": _goal_distance_similarity,
}


def make_similarity(name: str | Similarity, **kwargs) -> Similarity:
    """A similarity by name (``SIMILARITIES``), or a :class:`Similarity` passed through."""
    if isinstance(name, Similarity):
        return name
    if name not in SIMILARITIES:
        raise ValueError(f"unknown similarity {name!r}; choose one of {sorted(SIMILARITIES)}")
    return SIMILARITIES[name](**kwargs)


# ----------------------------------------------------------------------------------------- energy


@dataclass
class EnergyTerms:
    """The parts of Eq. 3 for a batch (all (B,)); ``total`` = goal + action + state + predicate."""

    total: torch.Tensor
    goal: torch.Tensor                # -S (or the analytic goal term)
    action_penalty: torch.Tensor
    state_penalty: torch.Tensor
    predicate_penalty: torch.Tensor
    report: C.ConstraintReport        # all constraints, for display and least-violating ranking

    @property
    def soft_total(self) -> torch.Tensor:
        """The energy without the +inf of hard violations: what ranks candidates that all violate."""
        finite = lambda x: torch.where(torch.isinf(x), torch.zeros_like(x), x)
        return self.goal + finite(self.action_penalty) + finite(self.state_penalty) + finite(self.predicate_penalty)


class Energy:
    """Eq. 3 for a goal: call it as ``energy(rollout, steps, world_poses) -> EnergyTerms``.

    ``rollout`` is the world model's :class:`~nwm.world_model.Rollout` (latents (B, T', C, h, w));
    ``steps`` (B, T, 3) the metric per-step actions that produced it; ``world_poses`` (B, T, 3) the
    poses they reach in the map's frame (for the zones).
    """

    def __init__(self, world_model=None, *, goal_image: torch.Tensor | None = None,
                 goal_latent: torch.Tensor | None = None, similarity: str | Similarity = DEFAULT_SIMILARITY,
                 constraints: Sequence[C.Constraint] = (), frame_predicate=None, predicate_hard: bool = True,
                 predicate_weight: float = 1.0, goal_term=None, look_around: Sequence[float] = (0.0,)):
        self.world_model = world_model
        self.look_around = look_around_offsets(look_around)
        if goal_term is not None and len(self.look_around) > 1:
            raise ValueError("look_around turns imagined views for an image similarity; a goal_term reads poses")
        self.constraints = list(constraints)
        self.frame_predicate = frame_predicate
        self.predicate_hard, self.predicate_weight = predicate_hard, float(predicate_weight)
        self.goal_term = goal_term
        self.similarity = None
        if goal_term is None:
            if goal_image is None and goal_latent is None:
                raise ValueError("an Energy needs a goal: goal_image (3, H, W), goal_latent (C, h, w) or goal_term")
            self.similarity = make_similarity(similarity)
            needs_model = (self.similarity.space == "latent" and goal_latent is None) or \
                          (self.similarity.space == "pixels" and goal_image is None)
            if (needs_model or frame_predicate is not None) and world_model is None:
                raise ValueError(f"the {self.similarity.name!r} similarity with this goal (or a frame predicate) "
                                 "needs the world model to encode/decode; pass world_model")
            goal_image, goal_latent = (None if x is None else (x if x.dim() == 4 else x[None])
                                       for x in (goal_image, goal_latent))  # batch of 1
            if self.similarity.space == "latent":
                self.goal = goal_latent if goal_latent is not None else world_model.encode(goal_image)
            else:
                self.goal = goal_image if goal_image is not None else world_model.decode(goal_latent)
        elif frame_predicate is not None and world_model is None:
            raise ValueError("a frame predicate needs the world model to decode frames; pass world_model")

    @classmethod
    def pose_target(cls, target_pose, *, yaw_weight: float = 0.0, constraints: Sequence[C.Constraint] = (),
                    **kwargs) -> "Energy":
        """An energy whose goal term is the distance (m) of the final world pose to ``target_pose``
        (x, y, yaw) in the map's frame, plus ``yaw_weight`` x |wrapped yaw error| (rad)."""
        target = torch.as_tensor(target_pose, dtype=torch.float64)

        def term(rollout, steps, world_poses):
            final = world_poses[:, -1].double()
            t = target.to(final.device)
            return (final[:, :2] - t[:2]).norm(dim=-1) + yaw_weight * A.wrap_angle(final[:, 2] - t[2]).abs()

        return cls(goal_term=term, constraints=constraints, **kwargs)

    def __call__(self, rollout, steps: torch.Tensor, world_poses: torch.Tensor) -> EnergyTerms:
        if self.goal_term is not None:
            goal = self.goal_term(rollout, steps, world_poses).double()
        else:
            goal = -self._best_look(rollout, steps.shape[0])
        rollout = rollout.head(steps.shape[0])  # the straight views (the turned ones follow them)
        goal = goal.to(steps.device)
        action_rules = [c for c in self.constraints if c.is_action_rule]
        state_rules = [c for c in self.constraints if not c.is_action_rule]
        report = C.evaluate(steps, world_poses, self.constraints)
        action_penalty = C.evaluate(steps, world_poses, action_rules).penalty
        state_penalty = C.evaluate(steps, world_poses, state_rules).penalty
        predicate_penalty = torch.zeros_like(goal)
        if self.frame_predicate is not None:
            frames = rollout.frames(self.world_model)
            flagged = torch.as_tensor(self.frame_predicate(frames), device=goal.device).bool().sum(-1).double()
            predicate_penalty = torch.where(flagged > 0, torch.full_like(goal, math.inf), goal * 0) \
                if self.predicate_hard else self.predicate_weight * flagged
        total = goal + action_penalty + state_penalty + predicate_penalty
        return EnergyTerms(total, goal, action_penalty, state_penalty, predicate_penalty, report)

    def _best_look(self, rollout, rows: int) -> torch.Tensor:
        """(rows,) S of each candidate's last imagined frame, the best over its ``look_around`` views."""
        looks = len(self.look_around)
        if rollout.latents.shape[0] != looks * rows:
            raise ValueError(f"this energy looks around {looks} ways: roll each of the {rows} candidates out once per "
                             f"offset (score_candidates does), got {rollout.latents.shape[0]} rows")
        last = rollout.latents[:, -1]
        pred = last if self.similarity.space == "latent" else self.world_model.decode(last)
        return self.similarity(pred, self.goal.to(pred.device)).double().reshape(looks, rows).max(0).values


def look_around_offsets(offsets: Sequence[float]) -> tuple[float, ...]:
    """Yaw offsets (rad) with 0 first, each once: the straight view is always among them."""
    values = [float(x) for x in offsets]
    if not all(math.isfinite(x) and abs(x) <= math.pi for x in values):
        raise ValueError(f"look_around offsets must be finite yaws within +-pi rad, got {values}")
    return (0.0, *dict.fromkeys(x for x in values if x != 0.0))


def turned_last_step(steps: torch.Tensor, offset: float) -> torch.Tensor:
    """(B, T, 3) the candidates with their last step's yaw turned by ``offset``: the same positions, turned at the
    end."""
    turned = steps.clone()
    turned[:, -1, 2] += offset
    return turned


def _rollout_looks(world_model, context, steps, offsets, sampler, *, seed, time_skip, feedback, on_step):
    """One rollout of the rows (N, T, 3) per look-around offset, each with the same seed, so a row draws the same
    noise in every look (its turned views differ by the turn only, not by another imagining), joined offset-major
    into one Rollout. ``on_step(i, total)`` counts every look's predictions."""
    per_look = steps.shape[1] // time_skip
    rollouts = []
    for k, offset in enumerate(offsets):
        hook = None if on_step is None else (lambda i, z, k=k: on_step(k * per_look + i + 1, len(offsets) * per_look))
        rollouts.append(world_model.rollout(context, turned_last_step(steps, offset) if offset else steps, sampler,
                                            seed=seed, time_skip=time_skip, feedback=feedback, on_step=hook))
    return rollouts[0] if len(rollouts) == 1 else Rollout.joined(rollouts)


# ------------------------------------------------------------------ Eq. 4: expectation over rollouts


@dataclass
class Scores:
    """Energies of B candidates averaged over R stochastic rollouts (Eq. 4)."""

    energies: torch.Tensor     # (B,) mean total energy over the repeats (+inf if any repeat is +inf)
    per_repeat: torch.Tensor   # (B, R)
    soft: torch.Tensor         # (B,) mean energy without hard +inf terms
    feasible: torch.Tensor     # (B,) bool: finite energy in every repeat (no hard constraint or predicate hit)
    hard_counts: torch.Tensor  # (B,) hard violations (max over repeats)
    hard_excess: torch.Tensor  # (B,) summed excess of the hard constraints (max over repeats)
    counts: torch.Tensor       # (B,) all violations (max over repeats)
    steps: torch.Tensor        # (B, T, 3) metric per-step actions (after projection)
    poses: torch.Tensor        # (B, T, 3) poses relative to the start
    world_poses: torch.Tensor  # (B, T, 3)
    rollout: object            # the first repeat's Rollout (B candidates)
    terms: EnergyTerms         # of every rollout row (R*B,), repeat-major: row r*B + i is repeat r of i

    def order(self) -> torch.Tensor:
        """(B,) candidate indices best first: feasible ones by energy, then the others by fewest hard
        violations, smallest hard excess, lowest soft energy."""
        key = sorted(range(len(self.energies)), key=lambda i: (
            not bool(self.feasible[i]), int(self.hard_counts[i]), float(self.hard_excess[i]),
            _finite_or_inf(float(self.energies[i] if self.feasible[i] else self.soft[i]))))
        return torch.tensor(key, dtype=torch.long)


def _finite_or_inf(x: float) -> float:
    return x if math.isfinite(x) or x == -math.inf else math.inf


def derive_seed(*parts: int) -> int:
    """A 63-bit seed from integers (request seed, iteration, ...): independent streams per part."""
    return int(np.random.SeedSequence([int(p) % (2 ** 63) for p in parts]).generate_state(1, np.uint64)[0] >> 1)


def poses_of(steps: torch.Tensor, start_pose=(0.0, 0.0, 0.0)) -> tuple[torch.Tensor, torch.Tensor]:
    """Metric steps (B, T, 3) -> (poses relative to the start, world poses), both (B, T, 3)."""
    rel = A.integrate(torch.zeros_like(steps[..., 0, :]), steps)
    return rel, C.to_world(start_pose, rel)


def score_candidates(world_model, context: torch.Tensor, steps: torch.Tensor, energy, *, start_pose=(0.0, 0.0, 0.0),
                     sampler=None, seed: int = 0, repeats: int = 1, time_skip: int = 1, feedback: str = "latent",
                     on_step=None) -> Scores:
    """Roll out B candidates x R repeats as ONE batch and average their energies over the repeats.

    ``context`` latents (ctx, C, h, w) or (1, ctx, C, h, w), shared by all candidates; ``steps`` (B, T, 3)
    metric per-step actions (already projected). Repeat r of candidate i is batch row r*B + i, so it
    has its own noise (the world model derives a generator per row from ``seed``); an energy that looks around
    (``Energy.look_around``) gets the R*B rows once more per further offset, after them, with the same noise.
    ``on_step(i, total)`` reports rollout progress.
    """
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {repeats}")
    b = steps.shape[0]
    context = context if context.dim() == 5 else context[None]
    if context.shape[0] != 1:
        raise ValueError(f"planners take one shared context (1, ctx, C, h, w), got {tuple(context.shape)}")
    rows = b * repeats
    batch_steps = steps.repeat(repeats, 1, 1)
    rel, world = poses_of(steps, start_pose)
    rollout = _rollout_looks(world_model, context.expand(rows, *context.shape[1:]), batch_steps,
                             getattr(energy, "look_around", (0.0,)), sampler, seed=seed, time_skip=time_skip,
                             feedback=feedback, on_step=on_step)
    terms = energy(rollout, batch_steps, world.repeat(repeats, 1, 1))
    if isinstance(terms, torch.Tensor):  # a bare energy function: no constraint terms
        t = terms.double()
        z = torch.zeros_like(t)
        terms = EnergyTerms(t, t, z, z, z, C.evaluate(batch_steps, world.repeat(repeats, 1, 1), ()))
    per_repeat = torch.nan_to_num(terms.total.reshape(repeats, b), nan=math.inf, posinf=math.inf).T  # (B, R)
    grouped = lambda x: x.reshape(repeats, b)
    first = rollout.head(b)
    return Scores(
        energies=per_repeat.mean(1), per_repeat=per_repeat,
        soft=torch.nan_to_num(grouped(terms.soft_total), nan=math.inf, posinf=math.inf).mean(0),
        feasible=torch.isfinite(per_repeat).all(1),
        hard_counts=grouped(terms.report.hard_counts).max(0).values,
        hard_excess=grouped(terms.report.hard_excess).max(0).values,
        counts=grouped(terms.report.counts).max(0).values,
        steps=steps, poses=rel, world_poses=world, rollout=first, terms=terms)
