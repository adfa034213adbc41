"""``nwm serve``: start the explorer (FastAPI + viser behind one port) and print its URL."""
from __future__ import annotations

import sys


def add_serve_command(subparsers) -> None:
    p = subparsers.add_parser("serve", help="start the web explorer (FastAPI + viser on one port) and print its URL")
    p.add_argument("--host", default=None, help="bind address (default 127.0.0.1; anything else needs --token)")
    p.add_argument("--port", type=int, default=None, help="port (default 8000; 0 = any free port)")
    p.add_argument("--checkpoint", default=None, help="a world-model checkpoint file (ours, with its config)")
    p.add_argument("--shipped", default=None, metavar="NAME", help="a shipped model by its manifest name")
    p.add_argument("--untrained", action="store_true", help="random-weights tiny model (development and tests)")
    p.add_argument("--official", default=None, metavar="PATH",
                   help="an official facebook/nwm checkpoint (.pth.tar); needs --sd-vae and diffusers")
    p.add_argument("--sd-vae", default=None, metavar="DIR", help="local copy of stabilityai/sd-vae-ft-ema for --official")
    p.add_argument("--official-model", default=None, metavar="NAME", help="CDiT size of --official (default CDiT-XL/2)")
    p.add_argument("--dataset", action="append", default=None, metavar="NAME=DIR[,splits=DIR,config=FILE,name=N]",
                   help="a trajectory-folder dataset for start frames and replays (repeatable; default: "
                        "embedded=data/embedded when it exists). In the official layout name its split folder "
                        "(data_splits/<dataset>), its data_config.yaml and its section there, e.g. "
                        "mybot=datasets/mybot,splits=data_splits/mybot,config=config/data_config.yaml (its section: NAME "
                        "unless name=N)")
    p.add_argument("--config", default=None, metavar="FILE", help="server settings (YAML); flags override it")
    p.add_argument("--token", default=None, help="access token (required for a non-loopback --host)")
    p.add_argument("--threads", type=int, default=None, help="torch threads in the model worker (default 1)")
    p.add_argument("--data-dir", default=None, help="where sessions, exports and the log go")
    p.add_argument("--no-viser", action="store_true", help="do not start the 3D scene")
    p.add_argument("--compile", action="store_true", default=None,
                   help="torch.compile the model (2-3x faster after ~1 min of warm-up at start)")
    p.set_defaults(func=cmd_serve)


DATASET_OPTION_KEYS = {"splits": "splits", "config": "data_config", "name": "dataset"}


def parse_dataset_option(item: str) -> tuple[str, dict]:
    """``NAME=DIR[,splits=DIR,config=FILE,name=N]`` -> (NAME, a DatasetSpec's fields)."""
    name, sep, rest = item.partition("=")
    folder, *options = rest.split(",")
    if not sep or not name or not folder:
        raise ValueError(f"--dataset {item!r}: give NAME=DIR (a name for the dataset, then its folder)")
    spec = {"path": folder}
    for option in options:
        key, sep, value = option.partition("=")
        if not sep or key not in DATASET_OPTION_KEYS or not value:
            raise ValueError(f"--dataset {item!r}: {option!r} is not one of "
                             f"{', '.join(k + '=...' for k in DATASET_OPTION_KEYS)}")
        spec[DATASET_OPTION_KEYS[key]] = value
    if "data_config" in spec:  # an official config holds a section per dataset: by default the one named NAME
        spec.setdefault("dataset", name)
    return name, spec


def build_settings(args):
    from server.settings import DatasetSpec, Settings
    overrides = {"host": args.host, "port": args.port, "checkpoint": args.checkpoint, "shipped": args.shipped,
                 "token": args.token, "torch_threads": args.threads, "data_dir": args.data_dir,
                 "compile": getattr(args, "compile", None)}
    if args.untrained:
        overrides["untrained"] = True
    if args.no_viser:
        overrides["viser"] = False
    for key in ("official", "sd_vae", "official_model"):
        if getattr(args, key, None):
            overrides[key] = getattr(args, key)
    if getattr(args, "dataset", None):
        overrides["datasets"] = dict(parse_dataset_option(item) for item in args.dataset)
    if args.config:
        settings = Settings.from_yaml(args.config, **overrides)
    else:
        settings = Settings(**{k: v for k, v in overrides.items() if v is not None})
    if not settings.datasets:
        from nwm.checkpoints import REPO_ROOT
        embedded = REPO_ROOT / "data" / "embedded"
        if (embedded / "data_config.yaml").is_file():
            settings = settings.model_copy(update={"datasets": {"embedded": DatasetSpec(path=str(embedded))}})
    return settings


def cmd_serve(args) -> int:
    import socket

    from pydantic import ValidationError

    from server.app import Server, create_app
    from server.model_host import ModelUnavailable
    from server.settings import SettingsError
    try:
        settings = build_settings(args)
        settings.check_access()
        if settings.official:
            from server.model_host import check_official
            check_official(settings)       # clear message now, before the server starts
        if not (settings.checkpoint or settings.shipped or settings.untrained or settings.official):
            from nwm.checkpoints import shipped_names
            if not shipped_names():
                raise ModelUnavailable("No shipped model yet (checkpoints/manifest.json is absent): pass "
                                       "--checkpoint PATH, --shipped NAME, or --untrained for a random-weights "
                                       "development model.")
        app = create_app(settings)
    except (SettingsError, ModelUnavailable, ValidationError, ValueError) as e:
        print(f"nwm serve: {e}", file=sys.stderr)
        return 2
    sock = socket.socket(socket.AF_INET6 if ":" in settings.host else socket.AF_INET)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((settings.host, settings.port))
    except OSError as e:
        print(f"nwm serve: cannot bind {settings.host}:{settings.port}: {e}", file=sys.stderr)
        return 2
    port = sock.getsockname()[1]
    shown = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
    print(f"NWM Explorer: http://{shown}:{port}/   (API docs: http://{shown}:{port}/docs; log: {settings.log_path})",
          flush=True)
    if settings.token:
        print("An access token is required: enter it on the page.", flush=True)
    try:
        Server(app, log_level="warning", ws="websockets-sansio").run(sockets=[sock])
    except KeyboardInterrupt:   # uvicorn raises Ctrl-C again after its clean stop: quiet, as the `uvicorn` command
        pass
    return 0
