"""The planner rows of the navigation evaluation (``nwm.planning.navigation_eval``) and the decomposition
of the planning gap (issue 21): each planner run three times on the same candidates, one thing changed
per run.

Backends, i.e. what rolls a candidate out and what scores it (``BACKENDS``):
- ``nwm`` — the world model and the image energy (the paper's rows);
- ``oracle_wm`` — :class:`~nwm.planning.oracle.OracleWorldModel` (the true frames, through the same
  autoencoder) and the same image energy: a perfect world model;
- ``pose_oracle`` — the same oracle rollouts scored by :meth:`Energy.pose_target`, the distance of the
  final pose to the true goal pose: a perfect energy.
Every run of a planner uses the same seeds, so the ranked pools are the same policy samples and CEM's
first population the same draws. Then pose oracle vs policy is what the search and its parameterisation
lose, oracle WM vs pose oracle what the image energy loses, and world model vs oracle WM what the world
model loses (``decomposition``), each a paired difference over the examples with its standard error.

Per pool (the ranked samples; CEM's first population) the Spearman correlation of the energy with the
candidates' true final-position error says whether the energy tells the truth there.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from nwm.data import actions as A
from nwm.metrics import ate, pos_diff_norm, rpe, yaw_diff_norm
from nwm.planning.cem import plan_cem
from nwm.planning.energy import Energy, derive_seed
from nwm.planning.ranking import rank_policy_samples

BACKENDS = {"nwm": "NWM", "oracle_wm": "Oracle WM", "pose_oracle": "Pose oracle"}
ORACLE_BACKENDS = ("oracle_wm", "pose_oracle")
PAIRED_METRICS = ("ate", "pos_diff")  # reported as paired differences vs the policy sample
LOSSES = {"lost_to_search": ("pose_oracle", None), "lost_to_energy": ("oracle_wm", "pose_oracle"),
          "lost_to_world_model": ("nwm", "oracle_wm")}  # (row, reference row; None: the policy sample)

# ----------------------------------------------------------------------------------------- statistics


def mean_se(values) -> dict:
    """{"mean", "se"}: the standard error is std (ddof 1) / sqrt(n); 0 for a single value."""
    v = np.asarray(values, dtype=np.float64)
    se = float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else 0.0
    return {"mean": float(v.mean()), "se": se}


def paired_difference(values, reference) -> dict:
    """Mean ± se of the per-example differences ``values - reference`` (paired: the same examples)."""
    return mean_se(np.asarray(values, np.float64) - np.asarray(reference, np.float64))


def spearman(a, b) -> float:
    """Spearman rank correlation of two (n,) arrays; 0 where either is constant."""
    ra, rb = np.argsort(np.argsort(np.asarray(a))), np.argsort(np.argsort(np.asarray(b)))
    if ra.std() == 0 or rb.std() == 0:
        return 0.0
    return float(np.corrcoef(ra, rb)[0, 1])


def trajectory_errors(pred, gt) -> dict[str, np.ndarray]:
    """Per-example errors of predicted vs true poses (N, T, 3) in spacing units: ATE, RPE (official,
    translation, delta 1 frame), final position and final yaw error to the last true pose."""
    pred, gt = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    return {"ate": ate(pred, gt), "rpe": rpe(pred, gt), "pos_diff": pos_diff_norm(pred, gt[:, -1]),
            "yaw_diff": yaw_diff_norm(pred, gt[:, -1])}


def to_units(poses: torch.Tensor, spacing: float) -> np.ndarray:
    """Metric poses (..., 3) -> numpy (..., 3) in spacing units (yaw unchanged)."""
    return A.to_spacing_units(poses.detach().double().cpu().numpy(), spacing)


# ------------------------------------------------------------------------------------ the planner rows


def planner_keys(sample_counts) -> list[str]:
    return [f"policy_x{n}" for n in sample_counts] + ["cem"]


def planner_labels(backend: str, policy_name: str, sample_counts, cem) -> dict[str, str]:
    """Row key -> label of every planner run with ``backend`` (``cem`` its CEMConfig)."""
    name = BACKENDS[backend]
    labels = {f"{backend}_policy_x{n}": f"{name} + {policy_name} x{n}" for n in sample_counts}
    labels[f"{backend}_cem"] = (f"{name} CEM (N={cem.n_candidates}, k={cem.topk}, it={cem.iterations}, "
                                f"R={cem.repeats}, {cem.parameterisation})")
    return labels


@dataclass
class ExamplePlans:
    """One example's plans: predicted poses (T, 3) in spacing units per row key (and "policy": the first
    sample of the smallest pool, unranked), the energy's Spearman correlation per planner row, and the
    world model's CEM plan (the reference of the constraint table)."""

    preds: dict[str, np.ndarray] = field(default_factory=dict)
    spearman: dict[str, float] = field(default_factory=dict)
    cem_plan: object = None


def example_backends(wm, energy: Energy, oracle=None, item: dict | None = None) -> list[tuple[str, object, Energy]]:
    """(backend, world model, energy) per row family: the world model's, and with a
    :class:`~nwm.planning.oracle.DatasetOracle` the two oracle rows' at ``item``'s start pose."""
    backends = [("nwm", wm, energy)]
    if oracle is None:
        return backends
    start, goal = item["context_poses"][-1].double(), item["target_poses"][-1].double()
    truth = oracle.at(item["traj_name"], start.numpy())
    goal_in_start_frame = A.relative_pose(start, goal)  # the planners plan from (0, 0, 0)
    return backends + [("oracle_wm", truth, energy),
                       ("pose_oracle", truth, Energy.pose_target(goal_in_start_frame, constraints=energy.constraints))]


def plan_example(backends, context: torch.Tensor, policy, sampler, settings, index: int, gt: np.ndarray,
                 spacing: float) -> ExamplePlans:
    """Every planner (ranking pools, CEM) with every backend, seeded by the example ``index`` only, so
    the backends see the same candidates. ``gt`` (T, 3) the true poses in spacing units."""
    plans = ExamplePlans()
    truth_error = lambda poses: pos_diff_norm(to_units(poses, spacing), gt[-1])  # (n,) per candidate
    for backend, model, energy in backends:
        for n in settings.sample_counts:
            pool = rank_policy_samples(model, context, policy, energy, n=n, sampler=sampler,
                                       seed=derive_seed(settings.seed, index, n), repeats=settings.rank_repeats,
                                       time_skip=settings.time_skip)
            if n == settings.sample_counts[0]:
                plans.preds.setdefault("policy", to_units(pool.poses[0], spacing))  # one unranked sample
            key = f"{backend}_policy_x{n}"
            plans.preds[key] = to_units(pool.poses[pool.best], spacing)
            plans.spearman[key] = spearman(pool.energies.numpy(), truth_error(pool.poses))
        plan = plan_cem(model, context, energy, settings.cem_config(), sampler=sampler,
                        seed=derive_seed(settings.seed, index, 0), policy=policy)
        first = plan.iterations[0]  # the same draws for every backend
        plans.preds[f"{backend}_cem"] = to_units(plan.poses, spacing)
        plans.spearman[f"{backend}_cem"] = spearman(first.energies.numpy(), truth_error(first.poses))
        if backend == "nwm":
            plans.cem_plan = plan
    return plans


# ------------------------------------------------------------------------------------------ the results


def method_rows(labels: dict[str, str], preds: dict[str, list], gt: np.ndarray, examples: list[dict],
                spearman_of: dict[str, list]) -> dict:
    """Each method's mean ± se of every error over the examples, its paired difference vs the policy
    sample (``vs_policy``: ATE and final position) and, for planners, ``energy_spearman``; each example
    gets its own errors."""
    errors = {m: trajectory_errors(np.stack(preds[m]), gt) for m in labels}
    policy = trajectory_errors(np.stack(preds["policy"]), gt)
    rows = {}
    for m, label in labels.items():
        for k, ex in enumerate(examples):
            ex.setdefault("errors", {})[m] = {name: float(v[k]) for name, v in errors[m].items()}
        rows[m] = {"label": label, **{name: mean_se(v) for name, v in errors[m].items()},
                   "vs_policy": {name: paired_difference(errors[m][name], policy[name]) for name in PAIRED_METRICS}}
        if m in spearman_of:
            rows[m]["energy_spearman"] = mean_se(spearman_of[m])
    return rows


def decomposition(sample_counts, examples: list[dict]) -> dict:
    """Per planner: its three rows and what each step loses (``LOSSES``), as paired differences."""
    per_example = lambda key, metric: np.array([ex["errors"][key][metric] for ex in examples])
    out = {}
    for planner in planner_keys(sample_counts):
        row = lambda backend: f"{backend}_{planner}"
        out[planner] = {"rows": {b: row(b) for b in BACKENDS}}
        for loss, (backend, reference) in LOSSES.items():
            ref = "policy" if reference is None else row(reference)
            out[planner][loss] = {m: paired_difference(per_example(row(backend), m), per_example(ref, m))
                                  for m in PAIRED_METRICS}
    return out


def format_decomposition(results: dict) -> list[str]:
    """The printed decomposition: every planner row with its paired differences vs the policy sample and
    its energy's Spearman correlation, then what each step loses."""
    pm = lambda r: f"{r['mean']:6.3f} ± {r['se']:.3f}"
    oracle, rows = results["oracle"], {**results["methods"], **results["oracle_methods"]}
    groups = [[r for r in rows.values() if "energy_spearman" not in r]]  # Forward, the policy sample
    groups += [[rows[f"{b}_{p}"] for b in BACKENDS if f"{b}_{p}" in rows]
               for p in planner_keys(results["settings"]["sample_counts"])]
    width = max(len(r["label"]) for group in groups for r in group)
    lines = ["Planning gap: paired differences vs the policy sample (negative = better), the same candidates per "
             "planner; Spearman(E, err): each pool's energy vs its candidates' true final-position error"]
    if not oracle["available"]:
        lines.append(f"  (no oracle rows: {oracle['reason']})")
    lines.append(f"  {'method':<{width}} {'ATE':>15} {'dATE vs pol.':>15} {'dpos vs pol.':>15} {'Spearman(E,err)':>15}")
    for r in (r for group in groups for r in group):
        rho = pm(r["energy_spearman"]) if "energy_spearman" in r else "-"
        lines.append(f"  {r['label']:<{width}} {pm(r['ate']):>15} {pm(r['vs_policy']['ate']):>15} "
                     f"{pm(r['vs_policy']['pos_diff']):>15} {rho:>15}")
    if oracle["available"]:
        lines.append("ATE lost to the search (pose oracle - policy), the image energy (oracle WM - pose oracle) "
                     "and the world model (NWM - oracle WM), paired")
        lines.append(f"  {'planner':<{width}} {'search':>15} {'image energy':>15} {'world model':>15}")
        for planner, d in results["decomposition"].items():
            lines.append(f"  {planner:<{width}} " + " ".join(f"{pm(d[loss]['ate']):>15}" for loss in LOSSES))
    return lines
