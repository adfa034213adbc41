"""Which world model the server hosts, and its model card.

``load_world_model(settings)`` picks, in order: ``--checkpoint PATH``, ``--shipped NAME``, ``--untrained``,
then the shipped default when ``checkpoints/manifest.json`` names one. ``untrained_world_model()`` is the
random-weights tiny model used by tests and development; its card says it is untrained.
"""
from __future__ import annotations

import torch

from nwm.world_model import WorldModel

UNTRAINED_NAME = "untrained-tiny"


class ModelUnavailable(RuntimeError):
    """No model can be loaded with these settings; the message says what to do."""


def untrained_world_model(seed: int = 0) -> WorldModel:
    """A random-weights CDiT-Ti/2 (context 4, 16x16 latents) on a random TinyAutoencoder(64): the
    frames it imagines are noise-like. For tests and development only."""
    from nwm.models.autoencoder import TinyAutoencoder
    from nwm.models.cdit import CDiT_models
    gen_state = torch.random.get_rng_state()
    torch.manual_seed(seed)
    try:
        cdit = CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16)
        autoencoder = TinyAutoencoder(64)
    finally:
        torch.random.set_rng_state(gen_state)
    return WorldModel(cdit, autoencoder, device="cpu", name=UNTRAINED_NAME)


def image_size_of(wm: WorldModel) -> int:
    return int(getattr(wm.autoencoder, "image_size", 64))


def model_card(wm: WorldModel, source: str, trained: bool, extra: dict | None = None) -> dict:
    params = sum(p.numel() for p in wm.cdit.parameters())
    card = {
        "name": wm.name, "source": source, "trained": trained,
        "warning": None if trained else "UNTRAINED: random weights; the imagined frames are meaningless.",
        "config": {
            "cdit_params": params, "context_size": wm.context_size, "image_size": image_size_of(wm),
            "latent_size": int(wm.cdit.input_size), "latent_channels": int(wm.cdit.in_channels),
            "hidden_size": int(wm.cdit.hidden_size), "depth": len(wm.cdit.blocks),
            "metric_waypoint_spacing": wm.spacing, "use_actions": wm.use_actions,
            "diffusion": dict(wm.diffusion_kwargs), "device": str(wm.device),
        },
    }
    card.update(extra or {})
    return card


def available_models() -> list[dict]:
    from nwm.checkpoints import read_manifest, shipped_names
    try:
        names = shipped_names()
        default = read_manifest().get("default")
    except Exception:  # a broken manifest must not break the listing
        names, default = [], None
    rows = [{"name": n, "source": "shipped", "default": n == default} for n in names]
    rows.append({"name": UNTRAINED_NAME, "source": "untrained", "default": False})
    return rows


def load_named(name: str, device="cpu") -> tuple[WorldModel, dict]:
    """Load a model by id: a shipped name or ``untrained-tiny`` (never a path)."""
    from nwm.checkpoints import CheckpointError, read_manifest, validate_name
    if name == UNTRAINED_NAME:
        wm = untrained_world_model()
        return wm, model_card(wm, "untrained", False)
    validate_name(name)
    try:
        wm = WorldModel.from_shipped(name, device=device)
    except (CheckpointError, FileNotFoundError, KeyError) as e:
        raise ModelUnavailable(str(e)) from None
    entry = read_manifest()["models"].get(name, {})
    return wm, model_card(wm, "shipped", True, {"manifest": entry})


def load_world_model(settings) -> tuple[WorldModel, dict]:
    from nwm.checkpoints import CheckpointError, default_shipped, shipped_names
    device = None if settings.device == "auto" else settings.device
    if settings.checkpoint:
        try:
            wm = WorldModel.from_checkpoint(settings.checkpoint, device=device)
        except (CheckpointError, FileNotFoundError, KeyError, ValueError) as e:
            raise ModelUnavailable(f"Cannot load --checkpoint {settings.checkpoint}: {e}") from None
        return wm, model_card(wm, "checkpoint", True, {"path": settings.checkpoint})
    if settings.shipped:
        return load_named(settings.shipped, device or "cpu")
    if settings.untrained:
        return load_named(UNTRAINED_NAME)
    if shipped_names():
        return load_named(default_shipped(), device or "cpu")
    raise ModelUnavailable("No shipped model yet (checkpoints/manifest.json is absent): pass --checkpoint PATH, "
                           "--shipped NAME, or --untrained for a random-weights development model.")
