"""`nwm doctor`: what is installed and present, and what each absence disables."""
from __future__ import annotations

import importlib.util


def add_doctor_command(subparsers) -> None:
    p = subparsers.add_parser("doctor", help="what is installed and present, and what each absence disables")
    p.set_defaults(func=run_doctor)


def run_doctor(args) -> int:
    for name, ok, note in doctor_report():
        print(f"[{'x' if ok else ' '}] {name:55s} {note}")
    return 0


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
                 "no SD-VAE: official checkpoints cannot decode; pip install -e '.[official]'"))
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
