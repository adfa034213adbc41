"""`nwm plan` and `nwm rank`: plan toward a goal image with the world model, or rank a policy's samples."""
from __future__ import annotations

import json

import numpy as np

from nwm.data import actions as A
from nwm.model_cli import add_model_args, load_world_model, sampler_from_args
from nwm.planning import CEMConfig, Energy, constraint_from_dict, plan_cem, rank_policy_samples
from nwm.planning.cem import FINAL_CHOICES, FIRST_POPULATIONS, PARAMETERISATIONS
from nwm.planning.energy import DEFAULT_SIMILARITY, SIMILARITIES
from nwm.worlds.maps import FAMILIES


def add_plan_command(subparsers) -> None:
    p = subparsers.add_parser("plan", help="CEM toward a goal image on an embedded map; print the plan; write a PNG")
    add_model_args(p)
    _add_problem_args(p)
    add_cem_args(p)
    p.add_argument("--out", default="plan.png")
    p.set_defaults(func=run_plan)


def run_plan(args) -> int:
    """CEM toward a goal image on an embedded map; print the plan; write a PNG."""
    from tqdm.auto import tqdm
    from nwm.planning.problem import plan_figure, write_png
    wm = load_world_model(args)
    problem = _planning_problem(args, wm)
    energy = _energy(args, wm, problem)
    config = CEMConfig(**cem_overrides(args))
    bar = tqdm(total=config.iterations * config.horizon // config.time_skip, desc="CEM rollouts")
    result = plan_cem(wm, wm.encode(problem.context_images), energy, config, start_pose=problem.start_pose,
                      sampler=sampler_from_args(args, wm), seed=args.plan_seed,
                      on_step=lambda it, i, total: bar.update(1))
    bar.close()
    print(f"{problem.label}; goal seen from {[round(float(v), 2) for v in problem.goal_pose]}")
    print(f"CEM ({config.parameterisation}, N={config.n_candidates}, top-{config.topk}, {config.iterations} "
          f"iteration(s), {config.repeats} repeat(s)); model {wm.name}")
    print(" step   dx[m]   dy[m] dyaw[rad]     x[m]     y[m] yaw[rad]")
    for i, (step, pose) in enumerate(zip(result.steps.tolist(), result.world_poses.tolist())):
        print(f" {i + 1:4d} {step[0]:7.3f} {step[1]:7.3f} {step[2]:9.3f} {pose[0]:8.2f} {pose[1]:8.2f} {pose[2]:8.2f}")
    print(f"energy {result.energy:.4f} ({energy.similarity.name} similarity); feasible: "
          f"{'yes' if result.feasible else 'NO'}; plan from the {result.source}" +
          (f"; {result.message}" if result.message else ""))
    print(f"the plan ends {_goal_distance(result.world_poses[-1], problem.goal_pose)} from the goal pose "
          "(the oracle's truth; the planner saw only the goal image)")
    imagined = wm.decode(result.rollout.latents[0, -1])
    path = write_png(args.out, plan_figure(problem, result.world_poses.numpy(), imagined, wm.autoencoder.image_size))
    print(f"wrote {path}")
    return 0


def add_rank_command(subparsers) -> None:
    p = subparsers.add_parser("rank", help="rank policy samples by energy with the world model; table + PNG fan")
    add_model_args(p)
    _add_problem_args(p)
    p.add_argument("--n", type=int, default=16, help="samples (the paper: 16 or 32)")
    p.add_argument("--repeats", type=int, default=1, help="rollouts per sample, energies averaged")
    p.add_argument("--policy", default=None, help="NoMaD checkpoint (default: shipped, else the goal-blind fallback)")
    p.add_argument("--out", default="rank.png")
    p.set_defaults(func=run_rank)


def run_rank(args) -> int:
    """Sample policy trajectories, rank them by energy with the world model; print a table; write a PNG."""
    from tqdm.auto import tqdm
    from nwm.planning.policy import load_policy
    from nwm.planning.problem import rank_figure, write_png
    wm = load_world_model(args)
    problem = _planning_problem(args, wm)
    source = load_policy(args.policy, spacing=wm.spacing)
    energy = _energy(args, wm, problem)
    bar = tqdm(desc="rollout")

    def progress(stage, done, total):
        if stage == "rollout":
            bar.total, bar.n = total, done
            bar.refresh()

    policy = source(problem.context_images[None], problem.goal_image[None])
    result = rank_policy_samples(wm, wm.encode(problem.context_images), policy, energy, n=args.n,
                                 start_pose=problem.start_pose, sampler=sampler_from_args(args, wm),
                                 seed=args.plan_seed, repeats=args.repeats, on_progress=progress)
    bar.close()
    print(f"{problem.label}; goal seen from {[round(float(v), 2) for v in problem.goal_pose]}")
    print(f"policy: {source.name}" + ("  [FALLBACK: it never sees the goal]" if source.fallback else ""))
    print(" rank sample     energy  final x  final y final yaw  to the goal pose")
    for rank, i in enumerate(result.order.tolist()):
        pose = result.world_poses[i].tolist()[-1]
        print(f" {rank + 1:4d} {i:6d} {result.energies[i]:10.4f} {pose[0]:8.2f} {pose[1]:8.2f} {pose[2]:9.2f}  "
              f"{_goal_distance(pose, problem.goal_pose)}")
    if result.message:
        print(result.message)
    finals = wm.decode(result.rollout.latents[:, -1])
    path = write_png(args.out, rank_figure(problem, result.world_poses, result.energies, finals))
    print(f"wrote {path}")
    return 0


def _energy(args, wm, problem) -> Energy:
    """The energy toward the problem's goal image, with --similarity and every --constraint."""
    return Energy(wm, goal_image=problem.goal_image, similarity=args.similarity, constraints=_constraints(args))


def _constraints(args) -> list:
    """--constraint KIND (default parameters) or a JSON object, e.g. '{"kind": "max_speed", "metres_per_step": 0.2}'."""
    return [constraint_from_dict(json.loads(c) if c.lstrip().startswith("{") else {"kind": c})
            for c in args.constraint]


def _planning_problem(args, wm):
    from nwm.planning.problem import problem_from_dataset, problem_on_map
    if args.example is not None:
        return problem_from_dataset(args.data, args.example, context_size=wm.context_size,
                                    image_size=wm.autoencoder.image_size)
    return problem_on_map(args.family, args.seed, start=args.start, goal=args.goal, context_size=wm.context_size,
                          image_size=wm.autoencoder.image_size, spacing=wm.spacing, rng_seed=args.plan_seed)


def _goal_distance(pose, goal) -> str:
    pose, goal = np.asarray(pose, np.float64), np.asarray(goal, np.float64)
    return (f"{np.linalg.norm(pose[:2] - goal[:2]):.2f} m, "
            f"{np.degrees(abs(A.wrap_angle(pose[2] - goal[2]))):.0f} deg")


def _add_problem_args(p) -> None:
    """Where the planning problem comes from: an example of a dataset, or a map and poses."""
    p.add_argument("--data", default="data/embedded", help="world dataset for --example")
    p.add_argument("--example", type=int, default=None,
                   help="use navigation-eval example I of --data's test split (else a map: --family/--seed)")
    p.add_argument("--family", default="rooms", choices=FAMILIES, help="map family")
    p.add_argument("--seed", type=int, default=1_000_000, help="map seed (held-out maps from 1000000)")
    p.add_argument("--start", type=float, nargs=3, default=None, metavar=("X", "Y", "YAW"),
                   help="start pose in metres / radians (default: a random free pose)")
    p.add_argument("--goal", type=float, nargs=3, default=None, metavar=("X", "Y", "YAW"),
                   help="goal pose whose view is the goal image (default: 8 exploration frames ahead)")
    _add_energy_args(p)


def _add_energy_args(p) -> None:
    p.add_argument("--similarity", default=DEFAULT_SIMILARITY, choices=list(SIMILARITIES),
                   help="energy similarity (default psnr: it ranked best on the embedded world)")
    p.add_argument("--constraint", action="append", default=[],
                   help="constraint kind (e.g. forward_first) or JSON object; repeatable")
    p.add_argument("--plan-seed", type=int, default=0, help="seed of the planner's samples and rollouts, and of "
                   "the default start and goal drawn on the map (--start/--goal fix them)")


def add_cem_args(p, prefix: str = "") -> None:
    """CEM's settings; `nwm eval --planning` takes them with the prefix cem-."""
    p.add_argument(f"--{prefix}n-candidates", dest="n_candidates", type=int, default=120, help="CEM N (official 120)")
    p.add_argument(f"--{prefix}topk", dest="topk", type=int, default=5)
    p.add_argument(f"--{prefix}iterations", dest="iterations", type=int, default=1)
    p.add_argument(f"--{prefix}repeats", dest="repeats", type=int, default=3, help="rollouts per candidate")
    p.add_argument(f"--{prefix}parameterisation", dest="parameterisation", choices=PARAMETERISATIONS,
                   default="official")
    p.add_argument(f"--{prefix}final", dest="final", choices=FINAL_CHOICES, default="mean")
    p.add_argument(f"--{prefix}first", dest="cem_first", choices=FIRST_POPULATIONS, default="gaussian",
                   help="the first population: draws from the init preset (official) or the policy's samples "
                        "(needs per_step)")
    p.add_argument(f"--{prefix}init", dest="cem_init", default="embedded",
                   help="CEM init preset (embedded, recon, scand, sacson, tartan_drive)")


def cem_overrides(args) -> dict:
    """The CEMConfig fields that :func:`add_cem_args`'s options set."""
    return {"n_candidates": args.n_candidates, "topk": args.topk, "iterations": args.iterations,
            "repeats": args.repeats, "parameterisation": args.parameterisation, "final": args.final,
            "dataset": args.cem_init, "first": args.cem_first}
