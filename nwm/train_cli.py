"""`nwm train`, `nwm ship` and `nwm ship-policy`: train the models, then package them for the explorer."""
from __future__ import annotations

from pathlib import Path

from nwm.train.common import add_config_arguments, config_from_args


def add_train_command(subparsers) -> None:
    p = subparsers.add_parser("train", help="train the autoencoder, the world model, the decoder on its predictions, "
                                            "the NoMaD policy or the goal distance, or plot a log")
    p.add_argument("what", choices=["autoencoder", "world-model", "decoder", "policy", "goal-distance", "plot"])
    p.add_argument("config", help="YAML config, or for `plot` the run's log.jsonl")
    p.add_argument("--out", default="loss.png", help="`plot` only: output PNG")
    add_config_arguments(p)
    p.set_defaults(func=run_train)


def run_train(args) -> int:
    if args.what == "autoencoder":
        from nwm.train.autoencoder import train
    elif args.what == "world-model":
        from nwm.train.world_model import train
    elif args.what == "decoder":
        from nwm.train.decoder import train
    elif args.what == "policy":
        from nwm.train.policy import train
    elif args.what == "goal-distance":
        from nwm.train.goal_distance import train
    else:
        from nwm.train.plot import plot_log
        plot_log(args.config, args.out)
        print(f"wrote {args.out}")
        return 0
    print(f"latest checkpoint: {train(config_from_args(args), max_steps=args.max_steps)}")
    return 0


def add_ship_command(subparsers) -> None:
    p = subparsers.add_parser("ship", help="package trained models into checkpoints/<name> with a manifest entry")
    p.add_argument("name", help="model name (an id: letters, digits, '-', '_', '.')")
    p.add_argument("--autoencoder", default="runs/embedded-ae/checkpoints/latest.pt")
    p.add_argument("--world-model", default="runs/embedded-wm/checkpoints/latest.pt")
    p.add_argument("--keep-world-model", action="store_true",
                   help="keep the shipped world model and replace only the autoencoder (same encoder, e.g. "
                        "after `nwm train decoder`)")
    p.add_argument("--eval", default=None, help="eval.json from `nwm eval` to ship as metrics.json")
    p.add_argument("--description", default=None, help="the manifest's description (default: keep the current one)")
    p.set_defaults(func=run_ship)


def run_ship(args) -> int:
    from nwm.train.ship import ship
    world_model = None if args.keep_world_model else Path(args.world_model)
    entry = ship(args.name, autoencoder=Path(args.autoencoder), world_model=world_model,
                 eval_json=Path(args.eval) if args.eval else None, description=args.description)
    for component, info in entry["components"].items():
        print(f"{component}: {info['file']} ({info['bytes'] / 1e6:.1f} MB, sha256 {info['sha256'][:12]}...)")
    return 0


def add_ship_policy_command(subparsers) -> None:
    p = subparsers.add_parser("ship-policy", help="package a trained NoMaD into checkpoints/<name> (planning's policy)")
    p.add_argument("name", nargs="?", default="nomad-tiny", help="policy name (planning looks for nomad-tiny)")
    p.add_argument("--checkpoint", default="runs/embedded-nomad/checkpoints/latest.pt")
    p.add_argument("--eval", default=None, help="a JSON of the policy's measured metrics to ship beside it")
    p.add_argument("--description", default=None, help="the manifest's description (default: keep the current one)")
    p.set_defaults(func=run_ship_policy)


def add_ship_goal_distance_command(subparsers) -> None:
    p = subparsers.add_parser("ship-goal-distance", help="add a trained goal distance (a learned planning energy) "
                                                         "to a shipped model")
    p.add_argument("name", nargs="?", default="embedded-ti", help="the shipped model whose latents it reads")
    p.add_argument("--checkpoint", default="runs/embedded-goal-distance/checkpoints/latest.pt")
    p.add_argument("--eval", default=None, help="a JSON of its measured metrics to record in the manifest")
    p.set_defaults(func=run_ship_goal_distance)


def run_ship_goal_distance(args) -> int:
    from nwm.train.ship import ship_goal_distance
    entry = ship_goal_distance(args.name, checkpoint=Path(args.checkpoint),
                               eval_json=Path(args.eval) if args.eval else None)
    info = entry["components"]["goal_distance"]
    print(f"goal distance: {info['file']} ({info['bytes'] / 1e6:.1f} MB, sha256 {info['sha256'][:12]}...)")
    return 0


def run_ship_policy(args) -> int:
    from nwm.train.ship import ship_policy
    entry = ship_policy(args.name, checkpoint=Path(args.checkpoint), description=args.description,
                        eval_json=Path(args.eval) if args.eval else None)
    info = entry["components"]["policy"]
    print(f"policy: {info['file']} ({info['bytes'] / 1e6:.1f} MB, sha256 {info['sha256'][:12]}...)")
    return 0
