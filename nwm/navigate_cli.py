"""`nwm navigate`: one closed-loop episode to a far goal on a map (nwm.planning.navigate), and the options that
`nwm eval --navigate` shares with it."""
from __future__ import annotations

import functools
import json
from pathlib import Path

from nwm.model_cli import add_model_args, load_world_model, sampler_from_args
from nwm.planning.navigate import LOCALISERS, PLANNERS, NavigationConfig

DEFAULTS = NavigationConfig()


def add_navigation_args(p) -> None:
    """The loop's settings (NavigationConfig), chosen on the validation world (docs/planning.md)."""
    p.add_argument("--route-spacing", type=float, default=DEFAULTS.route_spacing,
                   help="metres between the route's goal images")
    p.add_argument("--execute", type=int, default=DEFAULTS.execute, help="steps of each plan executed")
    p.add_argument("--budget-factor", type=float, default=DEFAULTS.budget_factor,
                   help="step budget: this x the shortest path in frames, plus 8")
    p.add_argument("--localise", choices=LOCALISERS, default=DEFAULTS.localise,
                   help="how the robot finds itself on the route: odometry (its measured motion against the route's "
                        "node poses), latent (its last frame against the nodes' images) or distance_head (NoMaD's)")
    p.add_argument("--close-threshold", type=float, default=DEFAULTS.close_threshold,
                   help="distance_head: frames; a node nearer than this hands the subgoal to the next one")
    p.add_argument("--navigate-samples", type=int, default=DEFAULTS.n_samples, help="NoMaD samples ranked per plan")
    p.add_argument("--navigate-seed", type=int, default=DEFAULTS.seed)


def navigation_config(args) -> NavigationConfig:
    return NavigationConfig(route_spacing=args.route_spacing, execute=args.execute, budget_factor=args.budget_factor,
                            localise=args.localise, close_threshold=args.close_threshold,
                            n_samples=args.navigate_samples, seed=args.navigate_seed)


def build_navigator(args, config: NavigationConfig):
    """The world model, NoMaD and the sampler the options name, as a Navigator (called in each worker)."""
    from nwm.planning.navigate import Navigator
    from nwm.planning.policy import load_policy
    wm = load_world_model(args)
    policy = load_policy(args.policy, spacing=wm.spacing, horizon=8)
    return Navigator(wm, policy, config, sampler=sampler_from_args(args, wm))


def navigator_factory(args, config: NavigationConfig):
    return functools.partial(build_navigator, args, config)


def add_navigate_command(subparsers) -> None:
    p = subparsers.add_parser("navigate", help="drive closed loop to a far goal on a map: a route of goal images, "
                                               "plan, execute in the world (walls stop it), observe, plan again")
    add_model_args(p)
    add_navigation_args(p)
    p.add_argument("--map", nargs=2, metavar=("FAMILY", "SEED"), default=["rooms", "1070000"],
                   help="the map (default: a validation-world map)")
    p.add_argument("--start", nargs=3, type=float, metavar=("X", "Y", "YAW"), required=True)
    p.add_argument("--goal", nargs=3, type=float, metavar=("X", "Y", "YAW"), required=True)
    p.add_argument("--planner", choices=sorted(PLANNERS), default="nwm_rank")
    p.add_argument("--policy", default=None, help="NoMaD checkpoint (default: the shipped nomad-tiny)")
    p.add_argument("--out", default="runs/navigate", help="folder for episode.json and episode.png")
    p.set_defaults(func=run_navigate)


def run_navigate(args) -> int:
    from nwm.fileio import atomic_write_bytes
    from nwm.planning.route import Unreachable
    from nwm.worlds import make_map
    family, seed = args.map[0], int(args.map[1])
    world_map = make_map(family, seed)
    config = navigation_config(args)
    navigator = build_navigator(args, config)

    def told(ep, step):
        print(f"plan {len(ep.plans):3d}: node {step.closest} -> subgoal {step.subgoal} ({step.distance_frames:.1f} "
              f"frames), at ({step.executed[-1][0]:.2f}, {step.executed[-1][1]:.2f})"
              + ("  bumped a wall" if any(step.collided) else "") + f"  {step.seconds:.2f} s")
    try:
        ep = navigator.run(args.planner, world_map, args.start, args.goal, on_plan=told)
    except Unreachable as e:
        print(f"error: {e}; choose a start and a goal in free space that a path joins")
        return 2
    summary = ep.summary(config.success_radius)
    print(json.dumps(summary, indent=1))
    out = Path(args.out)
    atomic_write_bytes(out / "episode.json", json.dumps(ep.to_dict(config.success_radius), indent=1).encode())
    _draw(world_map, ep, out / "episode.png")
    print(f"wrote {out / 'episode.json'} and {out / 'episode.png'}")
    return 0


def _draw(world_map, ep, path: Path) -> None:
    import cv2
    import numpy as np

    from nwm.fileio import atomic_write_bytes
    from nwm.worlds.preview import draw_map
    image = draw_map(world_map, 512, trajectories=[np.asarray(ep.route), np.asarray(ep.poses)],
                     colours=[(240, 200, 40), (30, 110, 240)], marks=[ep.goal])
    atomic_write_bytes(path, cv2.imencode(".png", image[..., ::-1])[1].tobytes())
