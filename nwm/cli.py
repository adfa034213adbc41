"""The ``nwm`` command: doctor, world, train, eval, rollout, plan, rank."""
from __future__ import annotations

import argparse
import importlib.util
import sys
from importlib.metadata import entry_points
from pathlib import Path


# ----------------------------------------------------------------------------- doctor

def doctor_report() -> list[tuple[str, bool, str]]:
    """(component, present, what it enables or what its absence disables)."""
    import torch
    from nwm.checkpoints import REPO_ROOT, shipped_names
    rows = [("torch " + torch.__version__, True, f"{torch.get_num_threads()} intra-op threads")]
    cuda = torch.cuda.is_available()
    rows.append(("CUDA device", cuda, torch.cuda.get_device_name(0) if cuda else
                 "CPU only: official CDiT-XL/2 sampling will be very slow; the embedded model is fine"))
    from nwm.precision import probe
    bf16 = probe("cuda" if cuda else "cpu")
    rows.append(("bf16 faster than fp32 here (precision auto)", bf16.worth_timing, bf16.summary()))
    has_diffusers = importlib.util.find_spec("diffusers") is not None
    rows.append(("diffusers", has_diffusers, "SD-VAE adapter" if has_diffusers else
                 "no SD-VAE: official checkpoints cannot decode; pip install 'nwm-explorer[sdvae]'"))
    sd_vae = REPO_ROOT / "checkpoints" / "sd-vae-ft-ema" / "config.json"
    rows.append(("SD-VAE files (checkpoints/sd-vae-ft-ema)", sd_vae.is_file(),
                 "official latent space" if sd_vae.is_file() else "place stabilityai/sd-vae-ft-ema there for official models"))
    official = sorted((REPO_ROOT / "checkpoints" / "official").glob("*.pth.tar"))
    rows.append(("official NWM weights (checkpoints/official/*.pth.tar)", bool(official),
                 ", ".join(p.name for p in official) if official else
                 "only the embedded model; put cdit_xl_100000.pth.tar (facebook/nwm) there"))
    lpips_weights = REPO_ROOT / "checkpoints" / "lpips" / "alexnet_lpips.pt"
    rows.append(("LPIPS backbone (checkpoints/lpips)", lpips_weights.is_file(),
                 "LPIPS metric and energy" if lpips_weights.is_file() else "LPIPS disabled: PSNR/SSIM and latent energies only"))
    names = shipped_names()
    rows.append(("shipped embedded models", bool(names), ", ".join(names) if names else
                 "none yet: train with `make checkpoints`"))
    return rows


def cmd_doctor(args) -> int:
    for name, ok, note in doctor_report():
        print(f"[{'x' if ok else ' '}] {name:55s} {note}")
    return 0


# ----------------------------------------------------------------------------- train

def cmd_train(args) -> int:
    if args.what == "autoencoder":
        from nwm.train.autoencoder import train
    elif args.what == "world-model":
        from nwm.train.world_model import train
    elif args.what == "decoder":
        from nwm.train.decoder import train
    elif args.what == "policy":
        from nwm.train.policy import train
    else:
        from nwm.train.plot import plot_log
        plot_log(args.config, args.out)
        print(f"wrote {args.out}")
        return 0
    from nwm.train.common import config_from_args
    print(f"latest checkpoint: {train(config_from_args(args), max_steps=args.max_steps)}")
    return 0


# ----------------------------------------------------------------------------- rollout

def cmd_rollout(args) -> int:
    """Roll the model out along exploration paths of held-out maps; write truth vs imagination rows."""
    import numpy as np
    import torch
    from nwm.data import actions as A
    from nwm.data.transforms import images_to_tensor
    from nwm.train.common import set_threads
    from nwm.worlds import DATASET_SUPERSAMPLE, explore, make_map, render
    set_threads(args.threads)
    wm = _load_world_model(args)
    rng = np.random.default_rng(args.seed)
    rows = []
    ctx = wm.context_size
    for i in range(args.paths):
        world_map = make_map(args.families[i % len(args.families)], 1_000_000 + args.seed * 100 + i)  # held-out seeds
        path = explore(world_map, 1, ctx + args.steps, rng)[0]  # (ctx + T, 3) world poses
        frames = render(world_map, path, size=wm.autoencoder.image_size, supersample=DATASET_SUPERSAMPLE)
        context = wm.encode(images_to_tensor(frames[:ctx])[None])
        steps = torch.from_numpy(A.relative_pose(path[ctx - 1:-1], path[ctx:])).float()[None]
        out = wm.rollout(context, steps, _sampler(args, wm), seed=args.seed + i,
                         time_skip=args.time_skip, block=args.block, feedback=args.feedback)
        pred = out.frames(wm)[0]
        truth = frames[ctx - 1 + args.time_skip::args.time_skip]
        rows.append((frames[ctx - 1], truth, pred))
    from nwm.evaluate import rollout_grid_png
    last = torch.stack([images_to_tensor(r[0][None])[0] for r in rows])
    truth = torch.stack([images_to_tensor(r[1]) for r in rows])
    pred = torch.stack([r[2] for r in rows])
    print(f"wrote {rollout_grid_png(args.out, {'_examples': (last, truth, pred)})} "
          f"(rows: truth, imagination; model {wm.name})")
    return 0


def cmd_ship(args) -> int:
    from nwm.train.ship import ship
    world_model = None if args.keep_world_model else Path(args.world_model)
    entry = ship(args.name, autoencoder=Path(args.autoencoder), world_model=world_model,
                 eval_json=Path(args.eval) if args.eval else None, description=args.description)
    for component, info in entry["components"].items():
        print(f"{component}: {info['file']} ({info['bytes'] / 1e6:.1f} MB, sha256 {info['sha256'][:12]}...)")
    return 0


def cmd_ship_policy(args) -> int:
    from nwm.train.ship import ship_policy
    entry = ship_policy(args.name, checkpoint=Path(args.checkpoint), description=args.description,
                        eval_json=Path(args.eval) if args.eval else None)
    info = entry["components"]["policy"]
    print(f"policy: {info['file']} ({info['bytes'] / 1e6:.1f} MB, sha256 {info['sha256'][:12]}...)")
    return 0


def _load_world_model(args):
    from nwm.world_model import WorldModel
    speed = {"compile": args.compile, "precision": args.precision}
    if getattr(args, "checkpoint", None):
        return WorldModel.from_checkpoint(args.checkpoint, device=args.device, **speed)
    return WorldModel.from_shipped(getattr(args, "model", None), device=args.device, **speed)


def _sampler(args, wm):
    return wm.sampler(args.sampler, args.sampler_steps, timestep_spacing=args.timestep_spacing)


def cmd_eval(args) -> int:
    from nwm.evaluate import EvalSettings, evaluate, format_table
    from nwm.train.common import set_threads
    set_threads(args.threads)
    wm = _load_world_model(args)
    root = Path(args.data)
    if args.planning:
        return _eval_planning(args, wm, root)
    settings = EvalSettings(n_one_shot=args.n, n_rollouts=args.n_rollouts, sampler=args.sampler,
                            steps=args.sampler_steps, timestep_spacing=args.timestep_spacing,
                            horizons=tuple(args.horizons),
                            rollout_steps=args.rollout_steps, rollout_fps=args.rollout_fps,
                            feedback_modes=tuple(args.feedback), rollout_blocks=tuple(args.rollout_blocks),
                            context_noise=args.context_noise)
    train_root = Path(args.train_data or root)
    results = evaluate(wm, dataset_dir=root, test_split=root / "splits" / "test",
                       train_split=train_root / "splits" / "train", train_dataset_dir=train_root,
                       train_data_config=train_root / "data_config.yaml",
                       data_config=root / "data_config.yaml", image_size=wm.autoencoder.image_size,
                       settings=settings, out_dir=args.out)
    print(format_table(results))
    print(f"wrote {Path(args.out) / 'eval.json'} and {Path(args.out) / 'rollouts.png'}")
    return 0


def _eval_planning(args, wm, root: Path) -> int:
    """`nwm eval --planning`: the paper's Table 2 / Table 3 protocol (nwm.planning.navigation_eval)."""
    from nwm.planning.navigation_eval import NavigationSettings, format_navigation_table, run_navigation_eval
    if args.compare_similarities:
        return _compare_similarities(args, wm, root)
    settings = NavigationSettings(n=args.planning_n, sampler=args.sampler, steps=args.sampler_steps,
                                  timestep_spacing=args.timestep_spacing,
                                  sample_counts=tuple(args.sample_counts), rank_repeats=args.rank_repeats,
                                  similarity=args.similarity, cem=_cem_overrides(args), seed=args.plan_seed,
                                  constraint_parameterisation=args.constraint_parameterisation,
                                  time_skip=args.plan_time_skip)
    results = run_navigation_eval(wm, root, policy=args.policy, settings=settings, out_dir=args.out)
    print(format_navigation_table(results))
    print(f"wrote {results['path']}")
    return 0


def _compare_similarities(args, wm, root: Path) -> int:
    from nwm.planning.navigation_eval import format_similarity_table, run_similarity_comparison
    results = run_similarity_comparison(wm, root, policy=args.policy, out_dir=args.out, n=args.planning_n,
                                        n_samples=max(args.sample_counts), seed=args.plan_seed,
                                        sampler=_sampler(args, wm),
                                        time_skip=args.plan_time_skip)
    print(format_similarity_table(results))
    print(f"wrote {results['path']}")
    return 0


# ----------------------------------------------------------------------------- plan, rank

def _cem_overrides(args) -> dict:
    return {"n_candidates": args.n_candidates, "topk": args.topk, "iterations": args.iterations,
            "repeats": args.repeats, "parameterisation": args.parameterisation, "final": args.final,
            "dataset": args.cem_init}


def _constraints(args) -> list:
    """--constraint KIND (default parameters) or a JSON object, e.g. '{"kind": "max_speed", "metres_per_step": 0.2}'."""
    import json
    from nwm.planning import constraint_from_dict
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
    import numpy as np
    from nwm.data import actions as A
    pose, goal = np.asarray(pose, np.float64), np.asarray(goal, np.float64)
    return (f"{np.linalg.norm(pose[:2] - goal[:2]):.2f} m, "
            f"{np.degrees(abs(A.wrap_angle(pose[2] - goal[2]))):.0f} deg")


def cmd_plan(args) -> int:
    """CEM toward a goal image on an embedded map; print the plan; write a PNG."""
    from tqdm.auto import tqdm
    from nwm.planning import CEMConfig, Energy, plan_cem
    from nwm.planning.problem import plan_figure, write_png
    from nwm.train.common import set_threads
    set_threads(args.threads)
    wm = _load_world_model(args)
    problem = _planning_problem(args, wm)
    energy = Energy(wm, goal_image=problem.goal_image, similarity=args.similarity, constraints=_constraints(args))
    config = CEMConfig(**_cem_overrides(args))
    bar = tqdm(total=config.iterations * config.horizon // config.time_skip, desc="CEM rollouts")
    result = plan_cem(wm, wm.encode(problem.context_images), energy, config, start_pose=problem.start_pose,
                      sampler=_sampler(args, wm), seed=args.plan_seed,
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


def cmd_rank(args) -> int:
    """Sample policy trajectories, rank them by energy with the world model; print a table; write a PNG."""
    from tqdm.auto import tqdm
    from nwm.planning import Energy, rank_policy_samples
    from nwm.planning.policy import load_policy
    from nwm.planning.problem import rank_figure, write_png
    from nwm.train.common import set_threads
    set_threads(args.threads)
    wm = _load_world_model(args)
    problem = _planning_problem(args, wm)
    source = load_policy(args.policy, spacing=wm.spacing)
    energy = Energy(wm, goal_image=problem.goal_image, similarity=args.similarity, constraints=_constraints(args))
    bar = tqdm(desc="rollout")

    def progress(stage, done, total):
        if stage == "rollout":
            bar.total, bar.n = total, done
            bar.refresh()

    policy = source(problem.context_images[None], problem.goal_image[None])
    result = rank_policy_samples(wm, wm.encode(problem.context_images), policy, energy, n=args.n,
                                 start_pose=problem.start_pose, sampler=_sampler(args, wm),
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


def _add_model_args(p):
    p.add_argument("--model", default=None, help="shipped model name (default: the manifest's default)")
    p.add_argument("--checkpoint", default=None, help="path to one of our world-model checkpoints instead")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when present)")
    from nwm.diffusion import DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS, SAMPLERS, TIMESTEP_SPACINGS
    from nwm.world_model import PRECISIONS
    p.add_argument("--sampler", choices=SAMPLERS, default=DEFAULT_SAMPLER_KIND)
    p.add_argument("--sampler-steps", type=int, default=DEFAULT_SAMPLER_STEPS, help="denoising steps "
                   "(the default was chosen by bench/bench_frontier.py; the official protocol is ddpm 250 with "
                        "--timestep-spacing leading)")
    p.add_argument("--timestep-spacing", choices=TIMESTEP_SPACINGS, default=None,
                   help="which training steps the sampler visits: leading (official, DiT's respacing) or "
                        "trailing (from step 999 down); default: the model's (trailing for v-prediction)")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (1 is safest on a busy CPU)")
    p.add_argument("--compile", action="store_true",
                   help="torch.compile the denoiser and decoder (5-16 s per batch size here, then faster; "
                        "bench/results/levers.json)")
    p.add_argument("--precision", choices=PRECISIONS, default="fp32",
                   help="denoiser precision; auto = bf16 where it measured faster here")


def _add_problem_args(p):
    from nwm.worlds.maps import FAMILIES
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


def _add_energy_args(p):
    from nwm.planning.energy import SIMILARITIES
    p.add_argument("--similarity", default="psnr", choices=list(SIMILARITIES),
                   help="energy similarity (default psnr: it ranked best on the embedded world)")
    p.add_argument("--constraint", action="append", default=[],
                   help="constraint kind (e.g. forward_first) or JSON object; repeatable")
    p.add_argument("--plan-seed", type=int, default=0, help="seed of the planner's samples and rollouts, and of "
                   "the default start and goal drawn on the map (--start/--goal fix them)")


def _add_cem_args(p, prefix: str = ""):
    from nwm.planning.cem import FINAL_CHOICES, PARAMETERISATIONS
    p.add_argument(f"--{prefix}n-candidates", dest="n_candidates", type=int, default=120, help="CEM N (official 120)")
    p.add_argument(f"--{prefix}topk", dest="topk", type=int, default=5)
    p.add_argument(f"--{prefix}iterations", dest="iterations", type=int, default=1)
    p.add_argument(f"--{prefix}repeats", dest="repeats", type=int, default=3, help="rollouts per candidate")
    p.add_argument(f"--{prefix}parameterisation", dest="parameterisation", choices=PARAMETERISATIONS,
                   default="official")
    p.add_argument(f"--{prefix}final", dest="final", choices=FINAL_CHOICES, default="mean")
    p.add_argument(f"--{prefix}init", dest="cem_init", default="embedded",
                   help="CEM init preset (embedded, recon, scand, sacson, tartan_drive)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="nwm", description="Navigation World Models: model, world, explorer.")
    sub = parser.add_subparsers(dest="command", required=True)
    from nwm.planning.cem import PARAMETERISATIONS
    from nwm.planning.energy import SIMILARITIES
    from nwm.world_model import FEEDBACK_MODES
    from nwm.worlds.maps import FAMILIES

    p = sub.add_parser("doctor", help="what is installed and present, and what each absence disables")
    p.set_defaults(func=cmd_doctor)

    p = sub.add_parser("train", help="train the autoencoder, the world model, the decoder on its predictions or the NoMaD policy, "
                                           "or plot a log")
    p.add_argument("what", choices=["autoencoder", "world-model", "decoder", "policy", "plot"])
    p.add_argument("config", help="YAML config, or for `plot` the run's log.jsonl")
    p.add_argument("--out", default="loss.png", help="`plot` only: output PNG")
    from nwm.train.common import add_config_arguments
    add_config_arguments(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("ship", help="package trained models into checkpoints/<name> with a manifest entry")
    p.add_argument("name", help="model name (an id: letters, digits, '-', '_', '.')")
    p.add_argument("--autoencoder", default="runs/embedded-ae/checkpoints/latest.pt")
    p.add_argument("--world-model", default="runs/embedded-wm/checkpoints/latest.pt")
    p.add_argument("--keep-world-model", action="store_true",
                   help="keep the shipped world model and replace only the autoencoder (same encoder, e.g. "
                        "after `nwm train decoder`)")
    p.add_argument("--eval", default=None, help="eval.json from `nwm eval` to ship as metrics.json")
    p.add_argument("--description", default=None, help="the manifest's description (default: keep the current one)")
    p.set_defaults(func=cmd_ship)

    p = sub.add_parser("ship-policy", help="package a trained NoMaD into checkpoints/<name> (planning's policy)")
    p.add_argument("name", nargs="?", default="nomad-tiny", help="policy name (planning looks for nomad-tiny)")
    p.add_argument("--checkpoint", default="runs/embedded-nomad/checkpoints/latest.pt")
    p.add_argument("--eval", default=None, help="a JSON of the policy's measured metrics to ship beside it")
    p.add_argument("--description", default=None, help="the manifest's description (default: keep the current one)")
    p.set_defaults(func=cmd_ship_policy)

    p = sub.add_parser("rollout", help="roll the world model out along held-out paths; write a PNG")
    _add_model_args(p)
    p.add_argument("--out", default="docs/rollout.png")
    p.add_argument("--paths", type=int, default=4, help="number of held-out paths (rows)")
    p.add_argument("--steps", type=int, default=8, help="frames per path")
    p.add_argument("--time-skip", type=int, default=1, help="compose this many steps per prediction (Eq. 2)")
    p.add_argument("--block", type=int, default=1, help="predictions per hop from one window before they are fed "
                                                        "back (must divide steps / time skip)")
    p.add_argument("--feedback", choices=FEEDBACK_MODES, default="latent")
    p.add_argument("--families", nargs="+", choices=FAMILIES, default=list(FAMILIES))
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_rollout)

    p = sub.add_parser("eval", help="one-shot, pose-retrieval, shuffled-action and rollout protocols (table + JSON)")
    _add_model_args(p)
    p.add_argument("--data", default="data/embedded", help="an NWM-format dataset folder with splits/{train,test}")
    p.add_argument("--out", default="runs/eval", help="folder for eval.json and rollouts.png")
    p.add_argument("--train-data", default=None, help="the dataset whose splits/train gives the mean-frame baseline "
                                                      "(default: --data; e.g. data/embedded for a validation world "
                                                      "made with `nwm world make --split test --seed 7`)")
    p.add_argument("--n", type=int, default=500, help="one-shot examples")
    p.add_argument("--n-rollouts", type=int, default=150)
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
    p.add_argument("--planning", action="store_true",
                   help="run the planning protocol instead (paper Table 2 + constraints); writes navigation.json")
    p.add_argument("--planning-n", type=int, default=100, help="--planning: examples (least forward-predictable)")
    p.add_argument("--sample-counts", type=int, nargs="+", default=[16, 32], help="--planning: ranking pools")
    p.add_argument("--rank-repeats", type=int, default=1, help="--planning: rollouts per policy sample")
    p.add_argument("--policy", default=None, help="--planning: NoMaD checkpoint (default: shipped, else fallback)")
    p.add_argument("--similarity", default="psnr", choices=list(SIMILARITIES), help="--planning: energy similarity")
    p.add_argument("--plan-seed", type=int, default=0, help="--planning: seed of the planners' samples and rollouts")
    p.add_argument("--constraint-parameterisation", choices=PARAMETERISATIONS, default=None,
                   help="--planning: CEM parameterisation of the constraint table (default: as the CEM row)")
    p.add_argument("--plan-time-skip", type=int, default=1, choices=[1, 2, 4, 8],
                   help="--planning: frames per prediction in the planners' rollouts (Eq. 2; 8 = the goal in one shot)")
    p.add_argument("--compare-similarities", action="store_true",
                   help="with --planning: rank one rolled-out pool per example by every similarity instead "
                        "(which S ranks best); writes similarities_skip<N>.json")
    _add_cem_args(p, prefix="cem-")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("plan", help="CEM toward a goal image on an embedded map; print the plan; write a PNG")
    _add_model_args(p)
    _add_problem_args(p)
    _add_cem_args(p)
    p.add_argument("--out", default="plan.png")
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("rank", help="rank policy samples by energy with the world model; table + PNG fan")
    _add_model_args(p)
    _add_problem_args(p)
    p.add_argument("--n", type=int, default=16, help="samples (the paper: 16 or 32)")
    p.add_argument("--repeats", type=int, default=1, help="rollouts per sample, energies averaged")
    p.add_argument("--policy", default=None, help="NoMaD checkpoint (default: shipped, else the goal-blind fallback)")
    p.add_argument("--out", default="rank.png")
    p.set_defaults(func=cmd_rank)

    from nwm.worlds_cli import add_world_commands
    add_world_commands(sub)
    # Commands of packages built on nwm (`nwm serve` from `server`) register through an entry point, so
    # nwm never imports them (dependencies point one way: server -> nwm).
    for command in entry_points(group="nwm.commands"):
        command.load()(sub)

    args = parser.parse_args(argv)
    return args.func(args) or 0


if __name__ == "__main__":
    sys.exit(main())
