"""The options that pick, load and sample a world model, shared by `nwm rollout`, `eval`, `plan` and `rank`."""
from __future__ import annotations

from nwm.diffusion import DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS, SAMPLERS, TIMESTEP_SPACINGS
from nwm.official import OFFICIAL_MODEL
from nwm.world_model import PRECISIONS, WorldModel


def add_model_args(p) -> None:
    p.add_argument("--model", default=None, help="shipped model name (default: the manifest's default)")
    p.add_argument("--checkpoint", default=None, help="path to one of our world-model checkpoints instead")
    p.add_argument("--official", default=None, metavar="PATH",
                   help="an official facebook/nwm checkpoint (.pth.tar) instead; needs --sd-vae and diffusers")
    p.add_argument("--sd-vae", default=None, metavar="DIR", help="local copy of stabilityai/sd-vae-ft-ema for --official")
    p.add_argument("--official-model", default=OFFICIAL_MODEL, metavar="NAME",
                   help=f"CDiT size of --official (default {OFFICIAL_MODEL})")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when present)")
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


def load_world_model(args):
    """--official (with --sd-vae) or --checkpoint if given, else the shipped --model (the manifest's default
    without one), run on --threads intra-op threads."""
    from nwm.train.common import set_threads
    set_threads(args.threads)
    speed = {"compile": args.compile, "precision": args.precision}
    if getattr(args, "official", None):
        from nwm.official import load_official
        return load_official(args.official, args.sd_vae, args.official_model, device=args.device, **speed)
    if getattr(args, "checkpoint", None):
        return WorldModel.from_checkpoint(args.checkpoint, device=args.device, **speed)
    return WorldModel.from_shipped(getattr(args, "model", None), device=args.device, **speed)


def sampler_from_args(args, wm):
    return wm.sampler(args.sampler, args.sampler_steps, timestep_spacing=args.timestep_spacing)
