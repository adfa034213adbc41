"""``nwm eval --planning``: the paper's goal-conditioned navigation protocol (Table 2) and its constraint
table (Table 3), on the test split of any NWM-format dataset (the embedded world's held-out maps).

Examples: :class:`~nwm.planning.navigation_set.PlanningEvalDataset` — 4 context frames, the goal is the frame 8
ahead (2 s), and the ``n`` (default 100) examples that moving straight forward predicts worst are kept.
Every method returns 8 poses relative to the last context frame; they are scored against the true
poses of frames curr+1..curr+8 in waypoint-spacing units (the official units: divided by the dataset's
``metric_waypoint_spacing``) with :mod:`nwm.metrics.trajectory` (evo's ATE and RPE, no alignment).
Each row reports mean ± standard error over the examples.

Methods:
- ``forward`` — the Forward baseline, "always forward-only motion": 8 steps straight ahead along the
  start heading at ``forward_step`` spacing units per frame (default 1.0 = ``metric_waypoint_spacing``,
  which is the dataset's mean step per frame by its definition), yaw 0: poses (k, 0, 0), k = 1..8.
  The test split's measured mean step is reported beside it.
- ``policy`` — the policy alone: ONE sample (the paper's NoMaD row), the first sample of the smallest
  ranking pool before ranking, so that the ranked rows differ from it only by the ranking.
- ``nwm_policy_x16`` / ``x32`` — :func:`~nwm.planning.ranking.rank_policy_samples`: n samples rolled
  out by the world model and scored by the energy to the goal image; the argmin is taken.
- ``nwm_cem`` — :func:`~nwm.planning.cem.plan_cem`, by default with the official settings (N 120,
  top-k 5, 1 iteration, 3 repeats, straight-line parameterisation); configurable for CPU runs.

Constraints: for each of the paper's three (forward_first, left_right_first, straight_then_forward, hard,
enforced by projection), CEM plans again with the same seed (so the same candidate draws) and the
constraint in its energy. By default these plans use the CEM row's settings, so the reference is the
``nwm_cem`` plan; with the official straight-line parameterisation a projection can only remove motion
(e.g. forward_first zeroes the last 3 steps' forward motion and there is no sideways motion to optimise),
so ``constraint_parameterisation="per_step"`` plans the reference and the constrained plans per step
instead (one more CEM run per example). Rel. δu = ‖final position − the unconstrained plan's final position‖
(spacing units), Rel. δφ = |wrap(final yaw − the unconstrained plan's final yaw)| (rad), and whether the
plan satisfies the constraint at every step, in every example.

Oracle rows (the planning gap, :mod:`nwm.planning.navigation_rows`): where the split's maps are known (an
embedded-world dataset), every planner row is run twice more with the same seeds, so on the same candidates:
with the oracle world model (``oracle_wm_*``: the renderer's true frames, the same image energy) and with
the pose-oracle energy (``pose_oracle_*``: distance of the final pose to the true goal pose). Every row
reports its paired difference vs the policy sample (``vs_policy``) and, for planners, the Spearman
correlation of each pool's energy with its true final-position error (``energy_spearman``);
``decomposition`` says what the search, the image energy and the world model each lose. Elsewhere the
oracle rows are absent and ``oracle.reason`` says why.

Policies: a NoMaD (the shipped tiny one or ``policy=PATH``) or, when none is present, the goal-blind
:class:`~nwm.planning.policy.RandomSmoothPolicy`; the output names it and flags the fallback.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from nwm.data import actions as A
from nwm.data.datasets import TrajectorySplit
from nwm.data.source import DataSource
from nwm.diffusion import DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS
from nwm.planning import constraints as C
from nwm.planning.cem import CEMConfig, plan_cem
from nwm.planning.energy import DEFAULT_SIMILARITY, Energy, derive_seed, look_around_offsets
from nwm.planning.navigation_rows import (ORACLE_BACKENDS, decomposition, example_backends, format_decomposition,
                                          mean_se, method_rows, paired_difference, plan_example, planner_labels,
                                          spearman, to_units, trajectory_errors)
from nwm.planning.navigation_set import PlanningEvalDataset
from nwm.planning.oracle import DatasetOracle

PAPER_CONSTRAINTS = ("forward_first", "left_right_first", "straight_then_forward")
METRICS = ("ate", "rpe", "pos_diff", "yaw_diff")


@dataclass
class NavigationSettings:
    n: int = 100                        # examples kept (least forward-predictable)
    goal_offset: int = 8                # frames ahead (2 s at 4 Hz)
    sampler: str = DEFAULT_SAMPLER_KIND
    steps: int = DEFAULT_SAMPLER_STEPS  # denoising steps per prediction
    timestep_spacing: str | None = None  # None: the model's default
    sample_counts: tuple = (16, 32)     # ranking pools
    rank_repeats: int = 1               # rollouts per policy sample, energies averaged
    similarity: str = DEFAULT_SIMILARITY  # energy similarity (nwm.planning.energy.SIMILARITIES)
    look_around: tuple = (0.0,)         # yaw offsets (rad) the energy looks around by (Energy.look_around)
    cem: dict = field(default_factory=dict)  # CEMConfig overrides (n_candidates, topk, iterations, repeats, ...)
    constraints: tuple = PAPER_CONSTRAINTS
    constraint_parameterisation: str | None = None  # None: as the CEM row; "per_step": free per-step actions
    forward_step: float = 1.0           # Forward baseline speed, spacing units per frame
    time_skip: int = 1                  # frames per prediction in the planners' rollouts (Eq. 2); 8 = one shot
    oracle_rows: bool = True            # the oracle WM / pose oracle rows where the maps are known
    seed: int = 0

    def __post_init__(self):
        if not self.sample_counts or min(self.sample_counts) < 1:
            raise ValueError("sample_counts must list pool sizes >= 1 (the paper's are 16 and 32), "
                             f"got {self.sample_counts}")
        self.sample_counts = tuple(sorted(set(int(n) for n in self.sample_counts)))
        self.constraints = tuple(self.constraints)
        self.look_around = look_around_offsets(self.look_around)
        self.cem_config(self.constraint_parameterisation)  # fail now, not after the first example

    def cem_config(self, parameterisation: str | None = None) -> CEMConfig:
        extra = {"parameterisation": parameterisation} if parameterisation else {}
        return CEMConfig(**{**self.cem, **extra, "horizon": self.goal_offset, "time_skip": self.time_skip})


def forward_baseline(horizon: int = 8, step: float = 1.0) -> np.ndarray:
    """The Forward baseline's poses (T, 3) in spacing units: (k * step, 0, 0), k = 1..T, at the nominal speed
    (the navigation set is chosen by :func:`~nwm.planning.navigation_set.forward_prediction_error`, which
    moves at each path's true speed)."""
    k = np.arange(1, horizon + 1, dtype=np.float64)
    return np.stack([k * step, np.zeros_like(k), np.zeros_like(k)], 1)


def mean_step(split: TrajectorySplit) -> float:
    """The split's mean distance between consecutive frames, in spacing units."""
    steps = [np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1) for p in split.poses.values()]
    return float(np.concatenate(steps).mean() / split.spacing)


def method_labels(policy_name: str, settings: NavigationSettings) -> dict[str, str]:
    """Row key -> label of the paper's rows (the world model's planners)."""
    labels = {"forward": "Forward", "policy": policy_name}
    labels.update(planner_labels("nwm", policy_name, settings.sample_counts, settings.cem_config()))
    return labels


def oracle_labels(policy_name: str, settings: NavigationSettings) -> dict[str, str]:
    """Row key -> label of the oracle rows (:mod:`nwm.planning.navigation_rows`)."""
    labels = {}
    for backend in ORACLE_BACKENDS:
        labels.update(planner_labels(backend, policy_name, settings.sample_counts, settings.cem_config()))
    return labels


def oracle_for(wm, split: TrajectorySplit, settings: NavigationSettings) -> tuple[DatasetOracle | None, str | None]:
    """The split's oracle (its maps known: an embedded-world dataset) and None, or None and why not."""
    reason = DatasetOracle.unavailable_reason(split.root) if settings.oracle_rows else "oracle_rows is off"
    return (None, reason) if reason else (DatasetOracle(split.root, wm), None)


def evaluate_navigation(wm, split: TrajectorySplit, policy_source, settings: NavigationSettings | None = None,
                        progress: bool = True) -> dict:
    """Run the protocol (module docstring) and return the results dict (see :func:`format_navigation_table`)."""
    from tqdm.auto import tqdm
    settings = settings or NavigationSettings()
    dataset = PlanningEvalDataset(split, goal_offset=settings.goal_offset, context_size=wm.context_size, n=settings.n)
    sampler = wm.sampler(settings.sampler, settings.steps, timestep_spacing=settings.timestep_spacing)
    constraints = {kind: C.constraint_from_dict({"kind": kind}) for kind in settings.constraints}
    oracle, oracle_reason = oracle_for(wm, split, settings)
    labels = method_labels(policy_source.name, settings)
    extra = oracle_labels(policy_source.name, settings) if oracle is not None else {}
    forward = forward_baseline(settings.goal_offset, settings.forward_step)
    preds, spearman_of = {m: [] for m in {**labels, **extra}}, {}
    gts, examples = [], []
    constrained = {k: {"du": [], "dphi": [], "satisfied": []} for k in constraints}
    start = time.time()
    for i in tqdm(range(len(dataset)), desc="navigation eval", disable=not progress):
        item = dataset[i]
        context_images, goal_image = item["context"][None], item["goal"][None]
        context = wm.encode(context_images)
        goal_latent = wm.encode(goal_image)[0]
        energy_for = lambda cs=(): Energy(wm, goal_image=goal_image[0], goal_latent=goal_latent,
                                          similarity=settings.similarity, constraints=cs,
                                          look_around=settings.look_around)
        energy = energy_for()
        gts.append(item["gt_waypoints"].numpy())
        policy = policy_source(context_images, goal_image)
        plans = plan_example(example_backends(wm, energy, oracle, item), context, policy, sampler, settings, i,
                             gts[-1], split.spacing)
        preds["forward"].append(forward)
        for m, pred in plans.preds.items():
            preds[m].append(pred)
        for m, rho in plans.spearman.items():
            spearman_of.setdefault(m, []).append(rho)
        _plan_constrained(wm, context, energy_for, plans.cem_plan, constraints, constrained, settings, sampler, i,
                          split.spacing, policy)
        examples.append({"traj_name": item["traj_name"], "curr_time": int(item["curr_time"]),
                         "forward_error": float(item["forward_error"]), "gt": gts[-1].tolist(),
                         "preds": {m: preds[m][-1].tolist() for m in preds}})
    rows = method_rows({**labels, **extra}, preds, np.stack(gts), examples, spearman_of)
    return {
        "protocol": "goal-conditioned navigation, paper Table 2 (+ Table 3 constraints)",
        "model": wm.name, "n": len(dataset), "goal_offset": settings.goal_offset,
        "units": f"waypoint spacing ({split.spacing:g} m); yaw in rad",
        "policy": {"name": policy_source.name, "uses_goal": policy_source.uses_goal,
                   "fallback": policy_source.fallback},
        "forward_baseline": {"step": settings.forward_step, "measured_mean_step": mean_step(split)},
        "settings": {**asdict(settings), "timestep_spacing": sampler.timestep_spacing,
                     "cem": settings.cem_config().to_dict(),
                     "constraint_cem": settings.cem_config(settings.constraint_parameterisation).to_dict()},
        "methods": {m: rows[m] for m in labels}, "constraints": _constraint_rows(constraints, constrained),
        "oracle": {"available": oracle is not None, "reason": oracle_reason},
        "oracle_methods": {m: rows[m] for m in extra},
        "decomposition": decomposition(settings.sample_counts, examples) if oracle is not None else {},
        "warnings": _warnings(policy_source), "examples": examples, "seconds": time.time() - start,
    }


def _warnings(policy_source) -> list[str]:
    if not policy_source.fallback:
        return []
    return [f"no NoMaD checkpoint: the policy rows use '{policy_source.name}', which never sees the "
            "goal; train one with `nwm train policy configs/embedded_nomad.yaml`"]


def _plan_constrained(wm, context, energy_for, plan, constraints: dict, constrained: dict, settings, sampler,
                      index: int, spacing: float, policy) -> None:
    """Table 3 for one example: CEM again with each constraint, the same seed as the CEM row; appends each
    plan's Rel. du, Rel. dphi and whether it satisfies its constraint to ``constrained``."""
    if not constraints:
        return
    cem_config, constraint_config = settings.cem_config(), settings.cem_config(settings.constraint_parameterisation)
    cem_seed = derive_seed(settings.seed, index, 0)
    reference = plan
    if constraint_config != cem_config:
        reference = plan_cem(wm, context, energy_for(), constraint_config, sampler=sampler, seed=cem_seed,
                             policy=policy)
    free = to_units(reference.poses[-1], spacing)  # the unconstrained plan's final pose
    for kind, constraint in constraints.items():
        c_plan = plan_cem(wm, context, energy_for([constraint]), constraint_config, sampler=sampler, seed=cem_seed,
                          policy=policy)
        final = to_units(c_plan.poses[-1], spacing)
        constrained[kind]["du"].append(float(np.linalg.norm(final[:2] - free[:2])))
        constrained[kind]["dphi"].append(float(abs(A.wrap_angle(final[2] - free[2]))))
        constrained[kind]["satisfied"].append(
            bool(C.satisfied(c_plan.steps[None], c_plan.world_poses[None], [constraint])[0]))


def _constraint_rows(constraints: dict, constrained: dict[str, dict[str, list]]) -> dict:
    """Each constraint's Rel. du and Rel. dphi (mean ± se) and how often its plans satisfied it."""
    return {kind: {"label": kind, "constraint": c.to_dict(), "rel_du": mean_se(constrained[kind]["du"]),
                   "rel_dphi": mean_se(constrained[kind]["dphi"]),
                   "satisfied": all(constrained[kind]["satisfied"]),
                   "satisfied_fraction": float(np.mean(constrained[kind]["satisfied"]))}
            for kind, c in constraints.items()}


def format_navigation_table(results: dict) -> str:
    pm = lambda r: f"{r['mean']:6.3f} ± {r['se']:.3f}"
    lines = [f"Goal-conditioned navigation ({results['goal_offset']} frames ahead), n={results['n']} least "
             f"forward-predictable examples; model {results['model']}; units: {results['units']}"]
    lines += [f"WARNING: {w}" for w in results["warnings"]]
    lines.append(f"  {'method':<48} {'ATE':>15} {'RPE':>15} {'final pos':>15} {'final yaw':>15}")
    for r in results["methods"].values():
        lines.append(f"  {r['label']:<48} " + " ".join(f"{pm(r[m]):>15}" for m in METRICS))
    fb = results["forward_baseline"]
    lines.append(f"  (Forward: {fb['step']:g} spacing/frame; the split's measured mean step is "
                 f"{fb['measured_mean_step']:.3f})")
    if results["constraints"]:
        cem = results["settings"]["constraint_cem"]
        lines.append(f"Constraints (hard), relative to the unconstrained CEM plan ({cem['parameterisation']} "
                     "parameterisation; paper Table 3)")
        lines.append(f"  {'constraint':<48} {'Rel. du':>15} {'Rel. dphi':>15} {'satisfied':>15}")
        for r in results["constraints"].values():
            sat = f"{'yes' if r['satisfied'] else 'NO'} ({100 * r['satisfied_fraction']:.0f}%)"
            lines.append(f"  {r['label']:<48} {pm(r['rel_du']):>15} {pm(r['rel_dphi']):>15} {sat:>15}")
    return "\n".join(lines + format_decomposition(results))


def run_navigation_eval(wm, data: DataSource, *, policy=None, settings: NavigationSettings | None = None,
                        out_dir=None, progress: bool = True, provenance: dict | None = None) -> dict:
    """Open ``data``'s test split, pick the policy (:func:`~nwm.planning.policy.load_policy`: ``policy`` path,
    else the shipped NoMaD, else the fallback), run :func:`evaluate_navigation`, write ``navigation.json``
    (with ``provenance``, the caller's record of what was scored, as its last key)."""
    settings = settings or NavigationSettings()
    split, source = _split_and_policy(wm, data, policy, settings.goal_offset, progress)
    results = evaluate_navigation(wm, split, source, settings, progress)
    if provenance is not None:
        results["provenance"] = provenance
    return _save(results, data.root, out_dir, "navigation.json")


def _split_and_policy(wm, data: DataSource, policy, horizon: int, progress: bool):
    """The held-out split of ``data`` and the policy source (:func:`~nwm.planning.policy.load_policy`:
    ``policy`` path, else the shipped NoMaD, else the fallback)."""
    from nwm.planning.policy import load_policy
    split = data.open_split("test", image_size=wm.autoencoder.image_size, preload=True, progress=progress)
    return split, load_policy(policy, spacing=split.spacing, horizon=horizon)  # small: on the CPU


def _save(results: dict, dataset_dir, out_dir, filename: str) -> dict:
    from nwm.fileio import atomic_write_bytes
    results["dataset"] = str(dataset_dir)
    if out_dir is not None:
        out = Path(out_dir) / filename
        atomic_write_bytes(out, json.dumps(results, indent=1).encode())
        results["path"] = str(out)
    return results


def compare_similarities(wm, split: TrajectorySplit, policy_source,
                         similarities=("latent", "latent_shift", "ssim", "psnr", "lpips", "dreamsim"),
                         *, n: int = 30, n_samples: int = 32, goal_offset: int = 8, sampler=None, seed: int = 0,
                         time_skip: int = 1, oracle: DatasetOracle | None = None, progress: bool = True) -> dict:
    """Which similarity S ranks best (issue: "measure which ranks best and make it the default").

    Per example (the least forward-predictable, as Table 2), one pool of ``n_samples`` policy samples is
    rolled out ONCE and every similarity scores the same predicted final frames, so the comparison is
    paired. Per similarity: the ATE and final-position error of its best-ranked sample (and the ATE's paired
    difference vs "latent"), and the Spearman correlation of its energy with the samples' true final-position
    error (1 = ranks perfectly). With an ``oracle`` (the split's maps known) every similarity also scores the
    true views at the same candidates (``oracle_similarities``): what the similarity loses by itself, apart
    from the world model. The pool's mean and oracle (the truly nearest sample) bound what ranking can do. A
    similarity whose weights are absent (LPIPS) is reported as skipped, with the reason."""
    from tqdm.auto import tqdm
    from nwm.planning.energy import make_similarity, poses_of
    sampler = sampler or wm.sampler()
    scorers, skipped = {}, {}
    for name in similarities:
        try:
            scorers[name] = make_similarity(name)
        except (FileNotFoundError, ImportError) as e:  # weights or a package absent here
            skipped[name] = str(e)
    dataset = PlanningEvalDataset(split, goal_offset=goal_offset, context_size=wm.context_size, n=n)
    backends = ("nwm", "oracle_wm") if oracle is not None else ("nwm",)
    per = {b: {name: {"ate": [], "pos_diff": [], "spearman": []} for name in scorers} for b in backends}
    pool = {"mean_ate": [], "oracle_ate": [], "mean_pos_diff": [], "oracle_pos_diff": []}
    for i in tqdm(range(len(dataset)), desc="similarities", disable=not progress):
        item = dataset[i]
        context_images, goal_image = item["context"][None], item["goal"][None]
        context = wm.encode(context_images)
        goal_latent = wm.encode(goal_image)[0]
        generator = torch.Generator().manual_seed(derive_seed(seed, i))
        _, steps = C.policy_steps(policy_source(context_images, goal_image)(n_samples, generator), n_samples)
        rel, world = poses_of(steps)
        errors = trajectory_errors(to_units(rel, split.spacing), item["gt_waypoints"].numpy()[None].repeat(n_samples, 0))
        for key, values in (("ate", errors["ate"]), ("pos_diff", errors["pos_diff"])):
            pool[f"mean_{key}"].append(values.mean())
            pool[f"oracle_{key}"].append(values[errors["pos_diff"].argmin()])
        energies = {name: Energy(wm, goal_image=goal_image[0], goal_latent=goal_latent, similarity=similarity)
                    for name, similarity in scorers.items()}   # one per similarity, scoring both views
        for backend in backends:
            model = wm if backend == "nwm" else oracle.at(item["traj_name"], item["context_poses"][-1].double().numpy())
            rollout = model.rollout(context.expand(n_samples, *context.shape[1:]), steps, sampler,
                                    seed=derive_seed(seed, i, 1), time_skip=time_skip)
            for name, energy in energies.items():
                total = energy(rollout, steps, world).total.double().numpy()
                best = int(np.argmin(total))
                per[backend][name]["ate"].append(errors["ate"][best])
                per[backend][name]["pos_diff"].append(errors["pos_diff"][best])
                per[backend][name]["spearman"].append(spearman(total, errors["pos_diff"]))
    rows = {b: _similarity_rows(per[b]) for b in backends}
    best = min(rows["nwm"], key=lambda name: rows["nwm"][name]["pos_diff"]["mean"]) if rows["nwm"] else None
    return {"protocol": "paired ranking of one rolled-out pool per example by each similarity", "model": wm.name,
            "policy": policy_source.name, "n": len(dataset), "n_samples": n_samples, "goal_offset": goal_offset,
            "time_skip": time_skip, "sampler": {"kind": sampler.kind, "steps": sampler.steps,
                                                   "timestep_spacing": sampler.timestep_spacing},
            "units": f"waypoint spacing ({split.spacing:g} m)", "similarities": rows["nwm"],
            "oracle_similarities": rows.get("oracle_wm", {}), "pool": {k: mean_se(v) for k, v in pool.items()},
            "skipped": skipped, "best_by_final_position": best}


def _similarity_rows(per: dict[str, dict[str, list]]) -> dict:
    """Mean ± se per similarity and metric, and the ATE's paired difference vs the "latent" similarity."""
    rows = {name: {k: mean_se(v) for k, v in values.items()} for name, values in per.items()}
    if "latent" in per:
        for name, row in rows.items():
            row["ate_vs_latent"] = paired_difference(per[name]["ate"], per["latent"]["ate"])
    return rows


def run_similarity_comparison(wm, data: DataSource, *, policy=None, out_dir=None, progress: bool = True,
                              **kwargs) -> dict:
    """Open the test split and the policy as :func:`run_navigation_eval` does, run
    :func:`compare_similarities` (``kwargs``; with the split's oracle where its maps are known), write
    ``similarities_skip<time skip>.json``."""
    split, source = _split_and_policy(wm, data, policy, kwargs.get("goal_offset", 8), progress)
    oracle = None if DatasetOracle.unavailable_reason(split.root) else DatasetOracle(split.root, wm)
    results = compare_similarities(wm, split, source, progress=progress, oracle=oracle, **kwargs)
    return _save(results, data.root, out_dir, f"similarities_skip{results['time_skip']}.json")


def format_similarity_table(results: dict) -> str:
    pm = lambda r: f"{r['mean']:6.3f} ± {r['se']:.3f}"
    lines = [f"Similarity comparison: {results['n']} examples x {results['n_samples']} {results['policy']} samples, "
             f"one rollout each (time skip {results['time_skip']}), scored by every similarity; "
             f"units: {results['units']}",
             f"  {'views':<12} {'similarity':<14} {'ATE of best':>16} {'vs latent':>16} {'final pos':>16} "
             f"{'Spearman(E, err)':>18}"]
    for views, rows in (("imagined", results["similarities"]), ("true", results.get("oracle_similarities", {}))):
        for name, r in rows.items():
            versus = pm(r["ate_vs_latent"]) if "ate_vs_latent" in r else ""
            lines.append(f"  {views:<12} {name:<14} {pm(r['ate']):>16} {versus:>16} {pm(r['pos_diff']):>16} "
                         f"{pm(r['spearman']):>18}")
    p = results["pool"]
    lines.append(f"  {'pool mean':<27} {pm(p['mean_ate']):>16} {'':>16} {pm(p['mean_pos_diff']):>16}")
    lines.append(f"  {'oracle':<27} {pm(p['oracle_ate']):>16} {'':>16} {pm(p['oracle_pos_diff']):>16}")
    lines += [f"  skipped {name}: {why}" for name, why in results["skipped"].items()]
    lines.append(f"  best by final position (imagined views): {results['best_by_final_position']}")
    return "\n".join(lines)
