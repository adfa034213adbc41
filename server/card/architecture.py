"""The architecture a card states, in numbers and in words, and the limits its shape sets: from the loaded model's
config or, for a model not loaded, from the manifest's config (its parameters counted on the meta device)."""
from __future__ import annotations

import functools

from server.card.records import dig

AUTOENCODERS = {"TinyAutoencoder": "tiny", "SDVAE": "sd-vae"}   # model_card's config names the class
AUTOENCODER_WORDS = {"tiny": "the tiny autoencoder", "sd-vae": "the SD-VAE"}
LARGE = 1e8   # parameters from which the card says "large": each denoising step takes seconds on a CPU


def architecture_of(card: dict) -> dict:
    """The architecture in numbers: from the loaded model's config (``cdit_params``, depth, width) or, for a card of
    a model not loaded, from the manifest's config, counting the parameters on the meta device."""
    config = card.get("config") or {}
    if "cdit_params" in config:
        return {"model": config.get("model") or card.get("official_model")
                or dig(card, "manifest", "components", "world_model", "config", "model"),
                "params": config.get("cdit_params"), "depth": config.get("depth"), "width": config.get("hidden_size"),
                "image_size": config.get("image_size"), "latent_size": config.get("latent_size"),
                "latent_channels": config.get("latent_channels"), "context_size": config.get("context_size"),
                "autoencoder": AUTOENCODERS.get(config.get("autoencoder"), config.get("autoencoder"))}
    wm = dig(card, "manifest", "components", "world_model", "config") or config.get("world_model") or config
    arch = {"model": wm.get("model"), "image_size": wm.get("image_size"), "latent_size": wm.get("latent_size"),
            "latent_channels": wm.get("latent_channels", 4), "context_size": wm.get("context_size"),
            "autoencoder": dig(wm, "autoencoder", "kind") or AUTOENCODERS.get(wm.get("autoencoder"))}
    if isinstance(arch["model"], str) and isinstance(arch["latent_size"], int):
        arch.update(count_params(arch["model"], arch["context_size"] or 4, arch["latent_size"],
                                 arch["latent_channels"] or 4))
    return arch


@functools.lru_cache(maxsize=16)
def count_params(model: str, context_size: int, latent_size: int, latent_channels: int) -> dict:
    import torch

    from nwm.models.cdit import CDiT_models
    if model not in CDiT_models:
        return {}
    with torch.device("meta"):
        m = CDiT_models[model](context_size=context_size, input_size=latent_size, in_channels=latent_channels)
    return {"params": sum(p.numel() for p in m.parameters()), "depth": len(m.blocks), "width": int(m.hidden_size)}


def arch_words(arch: dict) -> str:
    """'CDiT-Ti/2 world model (6.4 M parameters, depth 6, width 192), a conditional diffusion transformer that
    imagines 64x64 camera frames ...'."""
    parts = [f"{millions(arch['params'])} parameters" if arch.get("params") else "",
             f"depth {arch['depth']}" if arch.get("depth") else "",
             f"width {arch['width']}" if arch.get("width") else ""]
    inner = ", ".join(p for p in parts if p)
    what = f"{arch.get('model') or 'CDiT'} world model" + (f" ({inner})" if inner else "")
    size, ctx = arch.get("image_size"), arch.get("context_size")
    ae = AUTOENCODER_WORDS.get(arch.get("autoencoder"), "its autoencoder")
    frames = f"{size}x{size} camera frames" if size else "camera frames"
    return (f"{what}, a conditional diffusion transformer that imagines {frames} "
            f"from {ctx or 'its'} context frames and a relative move, as {latent_words(arch)} latents of {ae}")


def latent_words(arch: dict) -> str:
    c, s = arch.get("latent_channels"), arch.get("latent_size")
    return f"{c}x{s}x{s}" if c and s else "its"


def millions(n) -> str:
    return f"{n / 1e6:.1f} M" if n < LARGE else f"{n / 1e6:,.0f} M"


def shape_limits(arch: dict) -> list[dict]:
    """What its frame size and its parameter count rule out."""
    out = []
    size = arch.get("image_size")
    if size:
        out.append({"text": f"It sees and imagines {size}x{size} frames ({latent_words(arch)} latents): nothing finer "
                            "than that can appear in what it imagines.", "source": "config"})
    if arch.get("params"):
        params = f"{millions(arch['params'])} parameters ({arch.get('model') or 'CDiT'})"
        out.append({"text": f"A small model: {params}." if arch["params"] < LARGE else
                    f"A large model: {params}; on a CPU each denoising step takes seconds.", "source": "config"})
    return out
