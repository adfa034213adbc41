"""The ``nwm`` command: doctor, world, train, rollout."""
from __future__ import annotations

import argparse
import importlib.util
import sys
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
    rows.append(("bf16 on this CPU", torch.backends.mkldnn.is_available(),
                 "bf16 autocast for training and inference" if torch.backends.mkldnn.is_available() else "fp32 only"))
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
    else:
        from nwm.train.plot import plot_log
        plot_log(args.config, args.out)
        print(f"wrote {args.out}")
        return 0
    from nwm.train.world_model import load_config
    print(f"latest checkpoint: {train(load_config(args.config), max_steps=args.max_steps)}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="nwm", description="Navigation World Models: model, world, explorer.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("doctor", help="what is installed and present, and what each absence disables")
    p.set_defaults(func=cmd_doctor)

    p = sub.add_parser("train", help="train the autoencoder or the world model, or plot a training log")
    p.add_argument("what", choices=["autoencoder", "world-model", "plot"])
    p.add_argument("config", help="YAML config, or for `plot` the run's log.jsonl")
    p.add_argument("--max-steps", type=int, default=None, help="stop after this many more steps (resumable)")
    p.add_argument("--out", default="loss.png", help="`plot` only: output PNG")
    p.set_defaults(func=cmd_train)

    try:
        from nwm.worlds_cli import add_world_commands
        add_world_commands(sub)
    except ImportError:  # the worlds package is optional only while it is being built
        pass

    args = parser.parse_args(argv)
    return args.func(args) or 0


if __name__ == "__main__":
    sys.exit(main())
