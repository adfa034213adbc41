"""The official facebook/nwm model as its own code runs it: a ``.pth.tar`` that the official train.py wrote
(``ema`` and ``model`` state dicts, ``_orig_mod.`` prefixes when compiled, an ``argparse.Namespace``), one of the
CDiT sizes, and the SD-VAE (``stabilityai/sd-vae-ft-ema``) through diffusers from a local folder, at 224x224.

What a user can get wrong is checked before anything starts, each with one line that names the file and the fix
(:func:`check_official`): the checkpoint is read memory-mapped, so checking a 4 GB file reads its pickle and
shapes, not its weights. ``nwm serve --official`` and ``nwm eval --official`` both load through here.
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

from nwm.checkpoints import CheckpointError, load_checkpoint, load_into, model_state_dict

OFFICIAL_MODEL = "CDiT-XL/2"   # the size the official config trains and releases
INSTALL = "pip install -e '.[official]'"   # the extra that brings diffusers
# what save_pretrained writes (safetensors) and what older copies of stabilityai/sd-vae-ft-ema hold (.bin)
VAE_WEIGHTS = ("diffusion_pytorch_model.safetensors", "diffusion_pytorch_model.bin")


def official_name(model_name: str) -> str:
    """The id a hosted official model goes by: ``official-CDiT-XL_2``."""
    return "official-" + model_name.replace("/", "_")


def check_sd_vae(folder, need_diffusers: bool = True) -> Path:
    """CheckpointError unless ``folder`` holds the SD-VAE's config and weights (and diffusers is installed)."""
    if not folder:
        raise CheckpointError("--official needs --sd-vae DIR: a local copy of stabilityai/sd-vae-ft-ema (the folder "
                              f"with config.json and {VAE_WEIGHTS[0]}).")
    folder = Path(folder)
    if not (folder / "config.json").is_file():
        raise CheckpointError(f"No SD-VAE at {folder}: expected a local copy of stabilityai/sd-vae-ft-ema "
                              f"(config.json and {VAE_WEIGHTS[0]}).")
    if not any((folder / name).is_file() for name in VAE_WEIGHTS):
        raise CheckpointError(f"{folder} has the SD-VAE's config.json but no weights: copy {VAE_WEIGHTS[0]} (or "
                              f"{VAE_WEIGHTS[1]}) of stabilityai/sd-vae-ft-ema into it.")
    if need_diffusers and importlib.util.find_spec("diffusers") is None:
        raise CheckpointError(f"The SD-VAE at {folder} loads through diffusers, which is not installed: {INSTALL}.")
    return folder


def official_weights(checkpoint, model_name: str = OFFICIAL_MODEL) -> tuple[dict, dict]:
    """The EMA weights of an official checkpoint (memory-mapped, prefixes stripped) and their layout
    (``nwm.models.cdit.size_of``), after checking that the file is one and of ``model_name``'s size."""
    from nwm.models.cdit import size_of
    path = Path(checkpoint)
    if not path.is_file():
        raise CheckpointError(f"No official checkpoint at {path}: download facebook/nwm's .pth.tar and pass its "
                              "path (see checkpoints/README.md).")
    ckpt = load_checkpoint(path, mmap=True)
    if "config" in ckpt:
        raise CheckpointError(f"{path} is one of this project's checkpoints, not an official facebook/nwm one: "
                              "pass it with --checkpoint instead of --official.")
    if "ema" not in ckpt and "model" not in ckpt:
        raise CheckpointError(f"{path} is not an official facebook/nwm checkpoint (no 'ema' or 'model' weights; "
                              f"its keys: {', '.join(sorted(map(str, ckpt))[:8])}): pass a .pth.tar that the "
                              "official train.py wrote.")
    try:
        state = model_state_dict(ckpt, use_ema=True)
    except (CheckpointError, AttributeError) as e:   # AttributeError: 'ema' is not a dict at all
        raise CheckpointError(f"{path} is not an official facebook/nwm checkpoint ({e}).") from None
    size = size_of(state)
    if size is None:
        raise CheckpointError(f"{path} is not an official facebook/nwm checkpoint: its weights are not a CDiT's "
                              "(no x_embedder or pos_embed).")
    if size["name"] != model_name:
        held = size["name"] or f"CDiT of a size none has (hidden {size['hidden_size']}, depth {size['depth']})"
        fix = f"pass --official-model {size['name']}" if size["name"] else "pass a facebook/nwm checkpoint"
        raise CheckpointError(f"{path} holds a {held}, not the {model_name} that --official-model names: {fix}.")
    return state, size


def check_official(checkpoint, sd_vae, model_name: str = OFFICIAL_MODEL, need_diffusers: bool = True) -> dict:
    """Every check of :func:`load_official` without loading anything (the SD-VAE folder first: it is the cheaper
    check); returns the checkpoint's layout."""
    check_sd_vae(sd_vae, need_diffusers)
    return official_weights(checkpoint, model_name)[1]


def load_official(checkpoint, sd_vae, model_name: str = OFFICIAL_MODEL, *, autoencoder=None, device=None, **speed):
    """A :class:`~nwm.world_model.WorldModel` of an official checkpoint's EMA weights on the SD-VAE at ``sd_vae``
    (or on ``autoencoder``, a module of the same interface); ``speed``: ``precision`` and ``compile``."""
    from nwm.models.autoencoder import SDVAE
    from nwm.models.cdit import CDiT_models
    from nwm.world_model import WorldModel
    check_sd_vae(sd_vae, need_diffusers=autoencoder is None)
    state, size = official_weights(checkpoint, model_name)
    cdit = CDiT_models[model_name](context_size=size["context_size"], input_size=size["input_size"],
                                   in_channels=size["in_channels"])
    load_into(cdit, state, "CDiT")
    autoencoder = SDVAE(sd_vae) if autoencoder is None else autoencoder
    latent = autoencoder.image_size // autoencoder.downsample
    if latent != size["input_size"]:
        raise CheckpointError(f"{checkpoint} predicts {size['input_size']}x{size['input_size']} latents, but its "
                              f"autoencoder encodes {autoencoder.image_size}x{autoencoder.image_size} frames to "
                              f"{latent}x{latent}: the official models run at 224x224 (28x28 latents).")
    return WorldModel(cdit, autoencoder, device=device, name=official_name(model_name), **speed)


def weight_files(checkpoint, sd_vae) -> dict:
    """{role: file or folder} of an official model's weights, for provenance."""
    return {"world_model": Path(checkpoint), "autoencoder": Path(sd_vae)}


# ------------------------------------------------------------- random weights in the official layout
# What the suite, the benches and the GPU check load where no released weights can be had: files a user's
# copies would be, filled with random numbers.

# stabilityai/sd-vae-ft-ema's config.json (diffusers' AutoencoderKL): 83.7 M parameters, 224x224 -> 4x28x28.
SD_VAE_CONFIG = {
    "in_channels": 3, "out_channels": 3, "latent_channels": 4, "act_fn": "silu", "layers_per_block": 2,
    "norm_num_groups": 32, "sample_size": 256, "block_out_channels": [128, 256, 512, 512],
    "down_block_types": ["DownEncoderBlock2D"] * 4, "up_block_types": ["UpDecoderBlock2D"] * 4,
}


def write_random_sd_vae(folder, seed: int = 0, config: dict | None = None) -> Path:
    """An AutoencoderKL of ``config`` (default :data:`SD_VAE_CONFIG`) with random weights, saved as a local copy
    of the SD-VAE is (``save_pretrained``: config.json and diffusion_pytorch_model.safetensors); returns ``folder``."""
    import torch
    from diffusers.models import AutoencoderKL
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        AutoencoderKL(**(config or SD_VAE_CONFIG)).save_pretrained(str(folder))
    return Path(folder)


def random_cdit(model_name: str = OFFICIAL_MODEL, seed: int = 0):
    """A CDiT of the official build (context 4, 28x28 latents) whose every weight is drawn from N(0, 0.02):
    adaLN-Zero's initial zeros would make it predict nothing from its inputs, as a trained model never does."""
    import torch
    from nwm.models.cdit import CDiT_models
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        cdit = CDiT_models[model_name](context_size=4, input_size=28)
        for parameter in cdit.parameters():
            torch.nn.init.normal_(parameter, std=0.02)
    return cdit.eval()


def write_random_checkpoint(path, model_name: str = OFFICIAL_MODEL, seed: int = 0) -> dict:
    """A checkpoint as the official train.py saves one, of a :func:`random_cdit`: ``model`` and ``ema`` with the
    ``_orig_mod.`` prefixes of a compiled model, ``opt``, the ``argparse.Namespace`` of its flags, ``epoch``,
    ``train_steps``. Returns the EMA state dict (no prefixes), which is what must load. ``model`` differs from
    ``ema`` in one tensor only: that tells which was loaded, and torch.save stores the shared tensors once."""
    import argparse

    import torch
    ema = random_cdit(model_name, seed).state_dict()
    model = {**ema, "final_layer.linear.bias": ema["final_layer.linear.bias"] + 1.0}
    args = argparse.Namespace(config="config/nwm_cdit_xl.yaml", epochs=300, global_seed=0, log_every=100,
                              ckpt_every=2000, eval_every=10000, bfloat16=1, torch_compile=1)
    prefixed = lambda state: {"_orig_mod." + key: value for key, value in state.items()}
    torch.save({"model": prefixed(model), "ema": prefixed(ema), "opt": {"state": {}, "param_groups": []},
                "args": args, "epoch": 3, "train_steps": 100000}, path)
    return ema
