"""`nwm rollout` and `nwm eval`: the world model's rollouts along held-out paths, and its evaluation
protocols (one-shot, rollout, and with --planning the navigation protocol)."""
from __future__ import annotations

import sys
from pathlib import Path

from nwm.data_cli import add_data_args, data_source_from_args
from nwm.meter_cli import add_meter_args
from nwm.model_cli import add_model_args, load_world_model, sampler_from_args
from nwm.navigate_cli import add_navigation_args
from nwm.planning.cem import PARAMETERISATIONS
from nwm.planning.energy import DEFAULT_SIMILARITY, SIMILARITIES
from nwm.planning.navigate import PLANNERS
from nwm.planning.navigate_eval import WORLDS, NavigateSettings
from nwm.planning.navigation_eval import PAPER_CONSTRAINTS
from nwm.planning_cli import add_cem_args, cem_overrides
from nwm.world_model import FEEDBACK_MODES
from nwm.worlds.maps import FAMILIES


def add_rollout_command(subparsers) -> None:
    p = subparsers.add_parser("rollout", help="roll the world model out along held-out paths; write a PNG")
    add_model_args(p)
    p.add_argument("--out", default="docs/rollout.png")
    p.add_argument("--paths", type=int, default=4, help="number of held-out paths (rows)")
    p.add_argument("--steps", type=int, default=8, help="frames per path")
    p.add_argument("--time-skip", type=int, default=1, help="compose this many steps per prediction (Eq. 2)")
    p.add_argument("--block", type=int, default=1, help="predictions per hop from one window before they are fed "
                                                        "back (must divide steps / time skip)")
    p.add_argument("--feedback", choices=FEEDBACK_MODES, default="latent")
    p.add_argument("--families", nargs="+", choices=FAMILIES, default=list(FAMILIES))
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run_rollout)


def run_rollout(args) -> int:
    """Roll the model out along exploration paths of held-out maps; write truth vs imagination rows."""
    import numpy as np
    import torch
    from nwm.data import actions as A
    from nwm.data.transforms import images_to_tensor
    from nwm.worlds import DATASET_SUPERSAMPLE, explore, make_map, render
    wm = load_world_model(args)
    rng = np.random.default_rng(args.seed)
    rows = []
    ctx = wm.context_size
    for i in range(args.paths):
        world_map = make_map(args.families[i % len(args.families)], 1_000_000 + args.seed * 100 + i)  # held-out seeds
        path = explore(world_map, 1, ctx + args.steps, rng)[0]  # (ctx + T, 3) world poses
        frames = render(world_map, path, size=wm.autoencoder.image_size, supersample=DATASET_SUPERSAMPLE)
        context = wm.encode(images_to_tensor(frames[:ctx])[None])
        steps = torch.from_numpy(A.relative_pose(path[ctx - 1:-1], path[ctx:])).float()[None]
        out = wm.rollout(context, steps, sampler_from_args(args, wm), seed=args.seed + i,
                         time_skip=args.time_skip, block=args.block, feedback=args.feedback)
        pred = out.frames(wm)[0]
        truth = frames[ctx - 1 + args.time_skip::args.time_skip]
        rows.append((frames[ctx - 1], truth, pred))
    from nwm.evaluation.report import rollout_grid_png
    last = torch.stack([images_to_tensor(r[0][None])[0] for r in rows])
    truth = torch.stack([images_to_tensor(r[1]) for r in rows])
    pred = torch.stack([r[2] for r in rows])
    print(f"wrote {rollout_grid_png(args.out, {'_examples': (last, truth, pred)})} "
          f"(rows: truth, imagination; model {wm.name})")
    return 0


def add_eval_command(subparsers) -> None:
    p = subparsers.add_parser("eval", help="one-shot (beside baselines, a blur-oracle null and shuffled actions), "
                                           "coarse and hard pose retrieval, sharpness, shuffled-action and rollout "
                                           "protocols, paired error bars and provenance (table + JSON)")
    add_model_args(p)
    p.add_argument("--data", default="data/embedded", help="the data folder: <traj>/<i>.jpg and traj_data.pkl "
                                                           "(the embedded world's also holds splits/ and data_config.yaml)")
    add_data_args(p)
    p.add_argument("--out", default="runs/eval", help="folder for eval.json and rollouts.png")
    p.add_argument("--train-data", default=None, help="the dataset whose splits/train gives the mean-frame baseline "
                                                      "(default: --data; e.g. data/embedded for a validation world "
                                                      "made with `nwm world make --split test --seed 7`)")
    p.add_argument("--n", type=int, default=500, help="one-shot examples")
    p.add_argument("--n-rollouts", type=int, default=150, help="rollouts per feedback mode and block (0: one-shot only)")
    p.add_argument("--horizons", type=int, nargs="+", default=[1, 2, 4, 8], help="one-shot horizons in frames")
    p.add_argument("--rollout-steps", type=int, default=16)
    p.add_argument("--rollout-fps", type=int, default=4, choices=[1, 2, 4])
    p.add_argument("--feedback", nargs="+", default=list(FEEDBACK_MODES), choices=FEEDBACK_MODES)
    p.add_argument("--rollout-blocks", type=int, nargs="+", default=[1], metavar="B",
                   help="rollouts that predict B steps per hop from one window before feeding them back "
                        "(1: every step is fed back)")
    p.add_argument("--context-noise", type=float, default=None, metavar="STD",
                   help="noise std added to each fed-back frame, for a model trained with context-noise levels "
                        "(default: the checkpoint's rollout_context_noise, 0 unless it was trained for it)")
    p.add_argument("--official-sampler-n", type=int, default=50, metavar="N",
                   help="also score the official sampler (DDPM 250 steps, leading spacing) on the first N one-shot "
                        "examples at every horizon, as its own rows beside the default sampler, with the paired "
                        "difference (0: skip). Slow: 250 denoiser passes per frame, about 4-8 s per frame per "
                        "horizon on one CPU thread for the shipped CDiT-Ti (N=50 at 4 horizons: 15-25 min)")
    p.add_argument("--planning", action="store_true",
                   help="run the planning protocol instead (paper Table 2 + constraints); writes navigation.json")
    p.add_argument("--planning-n", type=int, default=100, help="--planning: examples (least forward-predictable)")
    p.add_argument("--sample-counts", type=int, nargs="+", default=[16, 32], help="--planning: ranking pools")
    p.add_argument("--rank-repeats", type=int, default=1, help="--planning: rollouts per policy sample")
    p.add_argument("--policy", default=None, help="--planning: NoMaD checkpoint (default: shipped, else fallback)")
    p.add_argument("--similarity", default=DEFAULT_SIMILARITY, choices=list(SIMILARITIES), help="--planning: energy similarity")
    p.add_argument("--look-around", type=float, nargs="+", default=[0.0], metavar="RAD",
                   help="--planning: yaw offsets (rad) the energy looks around by from each candidate's final "
                        "position, the best view scoring it (docs/planning-validation.md, Looking around); one rollout each")
    p.add_argument("--plan-seed", type=int, default=0, help="--planning: seed of the planners' samples and rollouts")
    p.add_argument("--constraints", nargs="*", choices=PAPER_CONSTRAINTS, default=list(PAPER_CONSTRAINTS),
                   help="--planning: the constraint table's constraints (none: skip the table, 3 CEM plans less "
                        "per example)")
    p.add_argument("--constraint-parameterisation", choices=PARAMETERISATIONS, default=None,
                   help="--planning: CEM parameterisation of the constraint table (default: as the CEM row)")
    p.add_argument("--plan-time-skip", type=int, default=1, choices=[1, 2, 4, 8],
                   help="--planning: frames per prediction in the planners' rollouts (Eq. 2; 8 = the goal in one shot)")
    p.add_argument("--no-oracle-rows", action="store_true",
                   help="--planning: skip the oracle world-model and pose-oracle rows (embedded-world datasets only)")
    p.add_argument("--compare-similarities", action="store_true",
                   help="with --planning: rank one rolled-out pool per example by every similarity instead "
                        "(which S ranks best); writes similarities_skip<N>.json")
    p.add_argument("--navigate", action="store_true",
                   help="run closed-loop navigation to far goals instead (no --data: it drives on a world's maps); "
                        "writes navigate.json")
    p.add_argument("--world", choices=sorted(WORLDS), default="validation",
                   help="--navigate: the validation world (choose settings here) or the test maps (score once)")
    p.add_argument("--navigate-n", type=int, default=100, help="--navigate: episodes")
    p.add_argument("--planners", nargs="+", choices=sorted(PLANNERS), default=list(NavigateSettings.planners),
                   help="--navigate: the planners, each on every episode")
    p.add_argument("--workers", type=int, default=1, help="--navigate: processes, one torch thread each")
    add_navigation_args(p)
    add_cem_args(p, prefix="cem-")
    add_meter_args(p)
    p.set_defaults(func=run_eval)


def run_eval(args) -> int:
    from nwm.data.source import DataSource
    from nwm.evaluate import EvalSettings, evaluate
    from nwm.evaluation.report import format_table
    if args.navigate:
        return _eval_navigate(args)
    wm = load_world_model(args)
    data = data_source_from_args(args.data, args)
    if args.planning:
        return _eval_planning(args, wm, data)
    if args.meter:
        from nwm.meter_cli import run_meter
        return run_meter(args, wm, data)
    settings = EvalSettings(n_one_shot=args.n, n_rollouts=args.n_rollouts, sampler=args.sampler,
                            steps=args.sampler_steps, timestep_spacing=args.timestep_spacing,
                            horizons=tuple(args.horizons),
                            rollout_steps=args.rollout_steps, rollout_fps=args.rollout_fps,
                            feedback_modes=tuple(args.feedback), rollout_blocks=tuple(args.rollout_blocks),
                            context_noise=args.context_noise, official_n=args.official_sampler_n)
    train = data if args.train_data is None else DataSource.from_options(args.train_data, dataset=args.dataset)
    results = evaluate(wm, data, train_data=train, image_size=wm.autoencoder.image_size, settings=settings,
                       out_dir=args.out, weights=weight_files(args))
    print(format_table(results))
    examples = results["one_shot"]["examples"]
    if examples["scored"] < examples["requested"]:
        print(f"--n {examples['requested']}: scored {examples['scored']}, as {examples['why']}")
    print(f"wrote {Path(args.out) / 'eval.json'} and {Path(args.out) / 'rollouts.png'}")
    return 0


def weight_files(args) -> dict:
    """{role: file} of the weights `nwm eval` scores (for provenance): --official's and its SD-VAE's, the shipped
    model's components, or --checkpoint and the tiny autoencoder file its config names (beside it when relative)."""
    if getattr(args, "official", None):
        from nwm.official import weight_files as official_weight_files
        return official_weight_files(args.official, args.sd_vae)
    if not getattr(args, "checkpoint", None):
        from nwm.checkpoints import default_shipped, resolve_shipped
        entry = resolve_shipped(args.model or default_shipped())
        return {role: Path(c["path"]) for role, c in entry.get("components", {}).items()}
    from nwm.checkpoints import load_checkpoint
    checkpoint = Path(args.checkpoint)
    autoencoder = (load_checkpoint(checkpoint).get("config") or {}).get("autoencoder") or {}
    files = {"world_model": checkpoint}
    if autoencoder.get("kind", "tiny") == "tiny":
        path = Path(autoencoder.get("path", checkpoint))
        files["autoencoder"] = path if path.is_absolute() else checkpoint.parent / path
    elif autoencoder.get("path"):
        files["autoencoder"] = Path(autoencoder["path"])
    return files


def _eval_planning(args, wm, data) -> int:
    """`nwm eval --planning`: the paper's Table 2 / Table 3 protocol (nwm.planning.navigation_eval)."""
    from nwm.planning.navigation_eval import NavigationSettings, format_navigation_table, run_navigation_eval
    if args.compare_similarities:
        return _compare_similarities(args, wm, data)
    settings = NavigationSettings(n=args.planning_n, sampler=args.sampler, steps=args.sampler_steps,
                                  timestep_spacing=args.timestep_spacing,
                                  sample_counts=tuple(args.sample_counts), rank_repeats=args.rank_repeats,
                                  similarity=args.similarity, look_around=tuple(args.look_around),
                                  cem=cem_overrides(args), seed=args.plan_seed,
                                  constraints=tuple(args.constraints),
                                  constraint_parameterisation=args.constraint_parameterisation,
                                  time_skip=args.plan_time_skip, oracle_rows=not args.no_oracle_rows)
    from nwm.evaluation.provenance import provenance
    from nwm.planning.policy import DEFAULT_NOMAD
    policy_file = Path(args.policy) if args.policy else (DEFAULT_NOMAD if DEFAULT_NOMAD.is_file() else None)
    scored = provenance({**weight_files(args), "policy": policy_file}, data.root)
    results = run_navigation_eval(wm, data, policy=args.policy, settings=settings, out_dir=args.out,
                                  provenance=scored)
    print(format_navigation_table(results))
    print(f"wrote {results['path']}")
    return 0


def _eval_navigate(args) -> int:
    """`nwm eval --navigate`: closed-loop navigation on a world's held-out maps (nwm.planning.navigate_eval)."""
    from nwm.evaluation.provenance import file_digests, git_state
    from nwm.precision import machine_json
    from nwm.navigate_cli import navigation_config, navigator_factory
    from nwm.planning.navigate_eval import evaluate_navigate, format_navigate_table, save
    from nwm.planning.policy import DEFAULT_NOMAD
    config = navigation_config(args)
    settings = NavigateSettings(world=args.world, n=args.navigate_n, planners=tuple(args.planners), config=config,
                                seed=args.navigate_seed)
    code = git_state()   # the code as the run starts: commits made while it runs do not run in it
    results = evaluate_navigate(navigator_factory(args, config), settings, workers=args.workers)
    policy = Path(args.policy) if args.policy else DEFAULT_NOMAD
    results["provenance"] = {"weights": {role: file_digests(path) for role, path in
                                         {**weight_files(args), "policy": policy}.items()},
                             "git": code, "command": list(sys.argv), "machine": machine_json(),
                             "sampler": {"kind": args.sampler, "steps": args.sampler_steps}}
    print(format_navigate_table(results))
    print(f"wrote {save(results, args.out)}")
    return 0


def _compare_similarities(args, wm, data) -> int:
    from nwm.planning.navigation_eval import format_similarity_table, run_similarity_comparison
    results = run_similarity_comparison(wm, data, policy=args.policy, out_dir=args.out, n=args.planning_n,
                                        n_samples=max(args.sample_counts), seed=args.plan_seed,
                                        sampler=sampler_from_args(args, wm),
                                        time_skip=args.plan_time_skip)
    print(format_similarity_table(results))
    print(f"wrote {results['path']}")
    return 0
