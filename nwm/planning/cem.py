"""The Cross-Entropy Method planner (paper Eq. 4; docs/reference.md, CEM planning).

Each iteration samples N candidates from a Gaussian, maps them to T metric per-step actions, projects
them onto the hard action rules, rolls out all N x R (repeats) of them as ONE batch through
``WorldModel.rollout`` (repeat r of candidate i is another noise draw), averages their energies over
the repeats, keeps the top-k and refits the Gaussian to them. Three parameterisations:

``official`` — one 3-vector s = (s0, s1, s2) per candidate in the official normalised action space:
    (s0, s1) is the normalised per-step (dx, dy), the same for every step; unnormalised
    (``actions.unnormalize_xy`` x spacing) it is a displacement d per step, so the path is the straight
    line through k*d, k = 1..T, in the start frame. The heading h = atan2(d_y, d_x) is taken at step 1
    and kept; the last step adds s2*pi. In the world model's convention (each step relative to the
    previous pose) that is

        step 1:        (d_x, d_y, h)
        steps 2..T-1:  (|d|, 0, 0)
        step T:        (|d|, 0, s2*pi)          (T = 1: (d_x, d_y, h + s2*pi))

    The official code feeds (d_x, d_y, 0) for steps 2..T to a model it drives in start-frame deltas;
    its logged positions are the cumulative sums k*d, i.e. this same straight line, which is what we
    roll out exactly. Init mu/std per dataset: ``OFFICIAL_INIT`` (official ``data_hyperparams_plan.yaml``).
    Quirk (``official_yaw_quirk``): the official refit takes mean/std of the elites' last-step vectors,
    whose yaw already includes x pi, and the next sampling (or the final rollout) multiplies by pi again,
    so the final turn is mean(s2)*pi^2. With the option on, each refit scales the yaw's mu and std by pi
    (for one iteration this changes only the final plan's last yaw); off (default), the refit is in s.

``per_step`` — a T x 3 Gaussian over metric per-step actions (dx, dy in m, dyaw in rad), initialised
    from the same dataset preset (``per_step_init``). Candidates are refit after projection, so the
    distribution follows the hard action rules.

``policy_noise`` — a Gaussian over the policy's latent space: the noises its diffusion denoises
    (``NoMaDSampler.from_noise``, 160 numbers for NoMaD: x_T and every step's draw), N(0, I) at the start,
    so every candidate of every iteration is a sample the policy could have drawn, and the search moves
    the policy's distribution toward the elites' samples instead of leaving it. Refit in that space; the
    final mean is the sample its mean noise denoises to.

First population (``first``): "gaussian" (official) — N draws from the init above; "policy" — N samples of
the policy the caller passes (``plan_cem(policy=...)``, e.g. NoMaD toward the goal image; for
``policy_noise`` the Gaussian's first draws already are):
the search then starts where the policy puts its mass (turns of 90 degrees and more, which the official
straight-line fan of +-20 degrees never reaches) and refits the per-step Gaussian to the best of them.

Final plan (``final``): "mean" (official) — the refit mean after the last iteration, projected; if it
violates a hard zone, the best feasible candidate seen instead (the message says so). "best" — the
lowest-energy feasible candidate of all iterations. If no candidate of any iteration is feasible, the
result says so (``feasible`` False, ``message``) and the plan is the least-violating candidate.
The plan is rolled out once more (R repeats, the first returned) for display and its energy.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Callable, Sequence

import torch

from nwm.data import actions as A
from nwm.planning import constraints as C
from nwm.planning.energy import EnergyTerms, Scores, derive_seed, poses_of, score_candidates

PARAMETERISATIONS = ("official", "per_step", "policy_noise")
FINAL_CHOICES = ("mean", "best")
FIRST_POPULATIONS = ("gaussian", "policy")

# Official data_hyperparams_plan.yaml: normalised (dx, dy) per step and s2 (x pi at the last step).
# "embedded": our world drives ~1 spacing unit (0.25 m) per frame with speed drifting +-30 %
# (nwm/worlds/explore.py): mu_dx = normalize(1 unit) = -0.0667; std_dx 0.04 = 0.15 units = 0.0375 m
# per step (one sigma of that drift); sideways and yaw spread as the official 0.1.
OFFICIAL_INIT: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "recon": ((-0.1, 0.0, 0.0), (0.02, 0.1, 0.1)),
    "tartan_drive": ((0.5, 0.0, 0.0), (0.07, 0.1, 0.1)),
    "scand": ((-0.25, 0.0, 0.0), (0.04, 0.1, 0.1)),
    "sacson": ((-0.33, 0.0, 0.0), (0.03, 0.1, 0.1)),
    "embedded": ((float(A.normalize_xy(torch.tensor([1.0, 0.0]))[0]), 0.0, 0.0), (0.04, 0.1, 0.1)),
}
PER_STEP_DY_STD_UNITS = 0.1  # sideways std per step, spacing units (robots barely slide sideways)
PER_STEP_YAW_STD = 0.1       # rad per step: sqrt(8) x 0.1 = 0.28 rad of final-heading spread


def per_step_init(dataset: str, spacing: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Metric per-step (mu, std) from a dataset's official init: the same forward speed and its spread,
    little sideways motion, yaw free to wander."""
    (mx, _, _), (sx, _, _) = OFFICIAL_INIT[dataset]
    half_range_x = (A.ACTION_MAX[0] - A.ACTION_MIN[0]) / 2  # normalised -> spacing units
    dx = float(A.unnormalize_xy(torch.tensor([mx, 0.0]))[0]) * spacing
    return (dx, 0.0, 0.0), (sx * half_range_x * spacing, PER_STEP_DY_STD_UNITS * spacing, PER_STEP_YAW_STD)


@dataclass
class CEMConfig:
    parameterisation: str = "official"
    horizon: int = 8                 # T steps of 0.25 s
    n_candidates: int = 120          # N
    topk: int = 5
    iterations: int = 1              # official README: --opt_steps 1
    repeats: int = 3                 # rollouts per candidate, energies averaged
    dataset: str = "embedded"        # init preset (OFFICIAL_INIT); mu/std override it
    mu: Sequence[float] | None = None   # official: (3,) normalised; per_step: (3,) or (T, 3) metric
    std: Sequence[float] | None = None
    official_yaw_quirk: bool = False
    final: str = "mean"
    first: str = "gaussian"          # the first population: "gaussian" (official) or "policy" samples
    time_skip: int = 1
    feedback: str = "latent"

    def __post_init__(self):
        if self.parameterisation not in PARAMETERISATIONS:
            raise ValueError(f"parameterisation must be one of {PARAMETERISATIONS}, got {self.parameterisation!r}")
        if self.final not in FINAL_CHOICES:
            raise ValueError(f"final must be one of {FINAL_CHOICES}, got {self.final!r}")
        for name in ("horizon", "n_candidates", "topk", "iterations", "repeats", "time_skip"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be a whole number >= 1, got {getattr(self, name)!r}")
        if self.topk > self.n_candidates:
            raise ValueError(f"topk ({self.topk}) cannot exceed n_candidates ({self.n_candidates})")
        if self.horizon % self.time_skip:
            raise ValueError(f"time_skip {self.time_skip} must divide the horizon {self.horizon}")
        if self.dataset not in OFFICIAL_INIT and (self.mu is None or self.std is None):
            raise ValueError(f"no CEM init for dataset {self.dataset!r}; known: {sorted(OFFICIAL_INIT)}, "
                             "or give mu and std")
        if self.official_yaw_quirk and self.parameterisation != "official":
            raise ValueError("official_yaw_quirk only applies to the official parameterisation")
        if self.first not in FIRST_POPULATIONS:
            raise ValueError(f"first must be one of {FIRST_POPULATIONS}, got {self.first!r}")
        if self.first == "policy" and self.parameterisation == "official":
            raise ValueError("a first population of policy samples needs the per_step or policy_noise "
                             "parameterisation")

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("mu", "std"):
            if d[k] is not None:
                d[k] = torch.as_tensor(d[k]).tolist()
        return d


# ------------------------------------------------------------------------------- parameterisations


def official_params_to_steps(params: torch.Tensor, horizon: int, spacing: float) -> torch.Tensor:
    """Official 3-vectors (N, 3) -> metric per-step actions (N, T, 3): the straight line k*d, heading
    atan2(d) from step 1, + s2*pi at the last step (module docstring)."""
    d = A.unnormalize_xy(params[:, :2]) * spacing                                 # (N, 2) metres per step
    heading = torch.atan2(d[:, 1], d[:, 0])                                         # (N,)
    k = torch.arange(1, horizon + 1, dtype=params.dtype, device=params.device)      # (T,)
    yaw = heading[:, None].expand(-1, horizon).clone()
    yaw[:, -1] = yaw[:, -1] + params[:, 2] * math.pi
    poses = torch.cat([k[None, :, None] * d[:, None, :], yaw[..., None]], -1)       # (N, T, 3) start frame
    previous = torch.cat([torch.zeros_like(poses[:, :1]), poses[:, :-1]], 1)
    return A.relative_pose(previous, poses)


def _init(config: CEMConfig, spacing: float, policy) -> tuple[torch.Tensor, torch.Tensor]:
    if config.parameterisation == "policy_noise":
        if not hasattr(policy, "from_noise"):
            raise ValueError("the policy_noise parameterisation searches a policy's latent space: pass a policy "
                             f"with from_noise (NoMaD), got {getattr(policy, 'name', type(policy).__name__)}")
        shape = (policy.noise_dim,)
        mu = torch.as_tensor(config.mu if config.mu is not None else torch.zeros(shape), dtype=torch.float64)
        std = torch.as_tensor(config.std if config.std is not None else torch.ones(shape), dtype=torch.float64)
    elif config.parameterisation == "official":
        mu, std = OFFICIAL_INIT.get(config.dataset, (None, None))
        mu = torch.as_tensor(config.mu if config.mu is not None else mu, dtype=torch.float64)
        std = torch.as_tensor(config.std if config.std is not None else std, dtype=torch.float64)
        shape = (3,)
    else:
        mu, std = per_step_init(config.dataset, spacing) if config.dataset in OFFICIAL_INIT else (None, None)
        mu = torch.as_tensor(config.mu if config.mu is not None else mu, dtype=torch.float64)
        std = torch.as_tensor(config.std if config.std is not None else std, dtype=torch.float64)
        shape = (config.horizon * 3,)
        mu, std = (x.expand(config.horizon, 3).reshape(-1) if x.numel() == 3 else x.reshape(-1) for x in (mu, std))
    if mu.shape != shape or std.shape != shape:
        raise ValueError(f"CEM mu/std must have {shape[0]} values for the {config.parameterisation} "
                         f"parameterisation, got {tuple(mu.shape)} and {tuple(std.shape)}")
    if (std < 0).any() or not torch.isfinite(std).all() or not torch.isfinite(mu).all():
        raise ValueError("CEM mu must be finite and std finite and >= 0")
    return mu, std.clone()


# ----------------------------------------------------------------------------------------- results


@dataclass
class CEMIteration:
    """One iteration's population, for display: all tensors are per candidate (N, ...)."""

    index: int
    params: torch.Tensor       # (N, 3) official vectors or (N, T*3) per-step actions
    steps: torch.Tensor        # (N, T, 3) metric per-step actions (projected)
    poses: torch.Tensor        # (N, T, 3) relative to the start
    world_poses: torch.Tensor  # (N, T, 3)
    energies: torch.Tensor     # (N,) mean over repeats; +inf = rejected by a hard constraint
    per_repeat: torch.Tensor   # (N, R)
    feasible: torch.Tensor     # (N,) bool
    violations: torch.Tensor   # (N,) violated (constraint, step) pairs, hard and soft
    hard_counts: torch.Tensor  # (N,) of those, hard
    hard_excess: torch.Tensor  # (N,) how far (m / rad) the hard ones are exceeded
    elites: torch.Tensor       # (k,) candidate indices, best first
    mu: torch.Tensor           # the Gaussian the population was drawn from
    std: torch.Tensor
    next_mu: torch.Tensor      # refit to the elites
    next_std: torch.Tensor
    seed: int                  # rollout seed of this iteration

    @property
    def best_energy(self) -> float:
        return float(self.energies[self.elites[0]])

    def to_dict(self) -> dict:
        """Plain lists (JSON) for streaming partial results; +inf energies become None."""
        energies = [e if math.isfinite(e) else None for e in self.energies.tolist()]
        return {"index": self.index, "params": self.params.tolist(), "steps": self.steps.tolist(), "poses": self.poses.tolist(),
                "world_poses": self.world_poses.tolist(), "energies": energies,
                "feasible": self.feasible.tolist(), "violations": self.violations.tolist(),
                "hard_violations": self.hard_counts.tolist(),
                "elites": self.elites.tolist(), "mu": self.mu.tolist(), "std": self.std.tolist(),
                "next_mu": self.next_mu.tolist(), "next_std": self.next_std.tolist(), "seed": self.seed}


@dataclass
class CEMResult:
    config: CEMConfig
    iterations: list[CEMIteration]
    params: torch.Tensor        # the plan's parameters
    steps: torch.Tensor         # (T, 3) metric per-step actions of the plan
    poses: torch.Tensor         # (T, 3) relative to the start
    world_poses: torch.Tensor   # (T, 3)
    rollout: object             # Rollout of the plan (batch 1)
    energy: float               # the plan's energy, mean over the repeats
    terms: EnergyTerms          # of the plan's R rollouts
    feasible: bool              # the plan satisfies every hard constraint
    message: str                # "" or why the plan is not the refit mean / not feasible
    seed: int
    source: str = "mean"        # "mean", "best" or "least_violating"
    energy_curve: list = field(default_factory=list)  # per iteration: best energy of the population


# ---------------------------------------------------------------------------------------- planner


def plan_cem(world_model, context: torch.Tensor, energy, config: CEMConfig | None = None, *,
             start_pose=(0.0, 0.0, 0.0), sampler=None, seed: int = 0, policy: Callable | None = None,
             on_iteration: Callable[[CEMIteration], None] | None = None,
             on_step: Callable[[int, int, int], None] | None = None) -> CEMResult:
    """Plan from one context (ctx, C, h, w) latents to the goal the ``energy`` describes.

    ``start_pose`` is the world pose of the last context frame (where zones are placed);
    ``energy(rollout, steps, world_poses)`` is an :class:`~nwm.planning.energy.Energy` (or any callable
    returning its terms or (B,) energies); hard action rules are taken from ``energy.constraints``.
    ``policy(n, generator)`` (as :func:`~nwm.planning.ranking.rank_policy_samples` takes it) draws the first
    population when ``config.first`` is "policy".
    ``on_iteration(it)`` is called after each iteration (raise in it to cancel);
    ``on_step(iteration, step, total)`` after each rollout step.
    """
    config = config or CEMConfig()
    spacing = float(world_model.spacing)
    constraints = list(getattr(energy, "constraints", ()))
    sampler = sampler or world_model.sampler()
    mu, std = _init(config, spacing, policy)
    n = config.n_candidates

    to_steps = lambda params: _to_steps(config, params, spacing, constraints, policy)

    def score(steps, rollout_seed, hook=None):
        return score_candidates(world_model, context, steps, energy, start_pose=start_pose, sampler=sampler,
                                seed=rollout_seed, repeats=config.repeats, time_skip=config.time_skip,
                                feedback=config.feedback, on_step=hook)

    iterations: list[CEMIteration] = []
    for it in range(config.iterations):
        params = _population(config, mu, std, it, derive_seed(seed, it, 0), policy)
        steps = to_steps(params)
        if config.parameterisation == "per_step":
            params = steps.double().reshape(n, -1)  # refit what was rolled out
        rollout_seed = derive_seed(seed, it, 1)
        hook = None if on_step is None else (lambda i, total, it=it: on_step(it, i, total))
        scores: Scores = score(steps, rollout_seed, hook)
        order = scores.order()
        elites = order[:config.topk]
        chosen = params[elites]
        next_mu = chosen.mean(0)
        next_std = chosen.std(0, correction=1 if len(elites) > 1 else 0)
        if config.official_yaw_quirk:
            next_mu[2], next_std[2] = next_mu[2] * math.pi, next_std[2] * math.pi
        record = CEMIteration(it, params, steps, scores.poses, scores.world_poses, scores.energies,
                              scores.per_repeat, scores.feasible, scores.counts, scores.hard_counts,
                              scores.hard_excess, elites, mu, std,
                              next_mu, next_std, rollout_seed)
        iterations.append(record)
        mu, std = next_mu, next_std
        if on_iteration is not None:
            on_iteration(record)

    # ---- the final plan
    message, source = "", config.final
    if not any(bool(r.feasible.any()) for r in iterations):
        source = "least_violating"
        params, steps = _pick(iterations, feasible=False)
        message = (f"no candidate of {config.iterations} iteration(s) x {n} satisfies the hard constraints"
                   f"{_start_hint(constraints, start_pose)}; returning the least-violating one")
    elif config.final == "best":
        params, steps = _pick(iterations, feasible=True)
    else:
        params = mu[None]
        steps = to_steps(params)
        _, world = poses_of(steps, start_pose)
        if not bool(C.evaluate(steps, world, constraints).feasible[0]):
            source = "best"
            params, steps = _pick(iterations, feasible=True)
            message = ("the mean of the elites violates a hard constraint (e.g. a forbidden zone between "
                       "feasible elites); returning the best feasible candidate instead")
    scores = score(steps, derive_seed(seed, config.iterations, 1))
    return CEMResult(config, iterations, params[0], scores.steps[0], scores.poses[0], scores.world_poses[0],
                     scores.rollout, float(scores.energies[0]), scores.terms,
                     bool(scores.feasible[0]), message, seed, source, [r.best_energy for r in iterations])


def _to_steps(config: CEMConfig, params: torch.Tensor, spacing: float, constraints, policy) -> torch.Tensor:
    """Candidate parameters (N, D) -> metric per-step actions (N, T, 3), projected onto the hard action rules."""
    t = config.horizon
    if config.parameterisation == "official":
        steps = official_params_to_steps(params, t, spacing)
    elif config.parameterisation == "policy_noise":
        steps = _policy_steps(policy.from_noise(params), len(params), t)
    else:
        steps = params.reshape(-1, t, 3)
    return C.project(steps.float(), constraints)


def _policy_steps(paths, n: int, horizon: int) -> torch.Tensor:
    """A policy's ``n`` paths -> the metric per-step actions (n, horizon, 3) of their first ``horizon`` steps."""
    steps = C.policy_steps(paths, n)[1]
    if steps.shape[1] < horizon:
        raise ValueError(f"the policy plans {steps.shape[1]} steps, fewer than CEM's horizon {horizon}")
    return steps[:, :horizon]


def _population(config: CEMConfig, mu, std, iteration: int, seed: int, policy) -> torch.Tensor:
    """Iteration ``iteration``'s N candidate parameters: draws from N(mu, std), or the policy's samples first
    (in the policy's latent space its first N(0, I) draws are those samples)."""
    n, generator = config.n_candidates, torch.Generator().manual_seed(seed)
    if iteration == 0 and config.first == "policy" and config.parameterisation == "per_step":
        if policy is None:
            raise ValueError("CEM's first population is the policy's samples (first='policy'): pass policy=")
        return _policy_steps(policy(n, generator), n, config.horizon).double().reshape(n, -1)
    return mu + std * torch.randn(n, mu.numel(), generator=generator, dtype=torch.float64)


def _pick(iterations: list[CEMIteration], feasible: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """(params (1, D), steps (1, T, 3)) over all iterations: the lowest-energy feasible candidate, or
    (feasible False) the least violating: fewest hard violations, then smallest hard excess."""
    if feasible:
        key = lambda r, i: (not bool(r.feasible[i]), float(r.energies[i]))
    else:
        key = lambda r, i: (int(r.hard_counts[i]), float(r.hard_excess[i]))
    _, r, i = min(((key(r, int(r.elites[0])), r, int(r.elites[0])) for r in iterations), key=lambda x: x[0])
    return r.params[i:i + 1], r.steps[i:i + 1]


def _start_hint(constraints, start_pose) -> str:
    zones = [c for c in constraints if c.hard and not c.is_action_rule]
    if not zones:
        return ""
    start = torch.as_tensor(start_pose, dtype=torch.float64)[None, None]  # a zero-length step at the start
    inside = [c.kind for c in zones if bool((c.excess(torch.zeros_like(start), start) > C.TOLERANCE).any())]
    return f" (the start pose lies inside a hard {inside[0]})" if inside else ""
