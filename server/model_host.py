"""Which world model the server hosts, and its model card.

``load_world_model(settings)`` picks, in order: ``--official PATH --sd-vae DIR`` (an official facebook/nwm
checkpoint with the SD-VAE), ``--checkpoint PATH``, ``--shipped NAME``, ``--untrained``, then the shipped
default when ``checkpoints/manifest.json`` names one. ``untrained_world_model()`` is the
random-weights tiny model used by tests and development; its card says it is untrained.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Optional

import torch

from nwm.world_model import WorldModel
from server.responses import Phase

UNTRAINED_NAME = "untrained-tiny"
UNTRAINED_ARCH = "CDiT-Ti/2"   # what untrained_world_model builds
WARM_UP_BATCHES = (1,)   # the warm-up before ready: one eager prediction (graphs are built after: server.model_speed)



@dataclass
class WarmUpProgress:
    """The warm-up before ready as it runs (``server.model_speed.ModelSpeed.warm_up``): its batch sizes, the
    seconds of those finished and when it started, so that readiness can say how long it has taken so far."""
    batch_sizes: tuple[int, ...] = ()
    seconds: dict[int, float] = field(default_factory=dict)
    started: Optional[float] = None

    def start(self, batch_sizes) -> None:
        self.batch_sizes, self.seconds, self.started = tuple(int(n) for n in batch_sizes), {}, time.monotonic()

    def finished(self, batch: int, seconds: float) -> None:
        self.seconds[batch] = seconds

    @property
    def elapsed_s(self) -> float:
        return 0.0 if self.started is None else time.monotonic() - self.started


@dataclass
class Readiness:
    """Where the model host stands at start-up, in the order it goes through it (``server.engine.Engine.load``):
    loading the weights, warming up (one eager prediction), measuring one forward pass (the unit cost of the
    estimates), then ready, with ``speeding_up`` graphs still being compiled in the background when ``compile``
    is on; or failed / stopped. While warming up, ``warm_ups_done`` of ``batch_sizes`` have finished,
    ``elapsed_s`` into it."""
    phase: Phase
    message: str
    batch_sizes: tuple[int, ...] = ()   # what the warm-up runs, one prediction each
    warm_ups_done: int = 0
    elapsed_s: float = 0.0
    speeding_up: int = 0   # once ready: graphs still being built in the background (eager until then)

    @property
    def ready(self) -> bool:
        return self.phase == "ready"


def readiness(engine, queue, settings) -> Readiness:
    """The model host's state, read from what the worker has done so far: the card appears when the weights
    are loaded, its ``speed`` after the warm-up, its ``forward_ms_batch1`` after the measurement."""
    if queue.init_error:
        return Readiness("failed", f"The model failed to load: {queue.init_error}")
    if queue.ready.is_set() and not queue.alive:
        return Readiness("stopped", "The model worker has stopped; restart the server.")
    batches = WARM_UP_BATCHES
    if engine.switching is not None:
        return switching(engine, batches)
    if queue.ready.is_set() and engine.wm is not None:
        return ready(engine.card, batches)
    if engine.wm is None:
        return Readiness("loading", "Loading the model's weights…", batches)
    if "speed" not in engine.card:
        return warming_up(engine.warm_up, batches)
    return Readiness("measuring", "Measuring the model's speed (the unit cost of the estimates)…", batches,
                     len(batches))


def ready(card: dict, batches: tuple[int, ...]) -> Readiness:
    """Ready, and while compiled graphs are still being built after ready (server.model_speed), which: the model
    answers meanwhile, eager (1.2-1.3x slower)."""
    speed = card.get("speed") or {}
    pending = speed.get("pending") or []
    message = f"The model {card.get('name', '')} is ready."
    if pending:
        sizes = ", ".join(str(task["batch"]) for task in pending)
        message += (f" Speeding up: compiling its graphs for batch {sizes} in the background (it runs eager until "
                    "then, 1.2-1.3x slower).")
    return Readiness("ready", message, batches, len(batches), speeding_up=len(pending))


def switching(engine, batches: tuple[int, ...]) -> Readiness:
    """A switch of the hosted model in words: loading the other model's weights, then its warm-up."""
    name, since = engine.switching
    progress = engine.warm_up
    if progress.started is None or progress.started < since:
        return Readiness("switching", f"Switching to {name}: loading its weights ({time.monotonic() - since:.0f} s)…",
                         batches)
    warm = warming_up(progress, batches)
    return Readiness("switching", f"Switching to {name}: {warm.message[0].lower()}{warm.message[1:]}", batches,
                     warm.warm_ups_done, warm.elapsed_s)


def warming_up(progress: WarmUpProgress, batches: tuple[int, ...]) -> Readiness:
    """The warm-up in words: one eager prediction (no graph is compiled before ready: server.model_speed), the
    time so far."""
    elapsed = progress.elapsed_s
    return Readiness("warming_up", f"Warming the model up: one prediction; {elapsed:.0f} s so far…", batches,
                     len(progress.seconds), round(elapsed, 1))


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
        cdit = CDiT_models[UNTRAINED_ARCH](context_size=4, input_size=16)
        autoencoder = TinyAutoencoder(64)
    finally:
        torch.random.set_rng_state(gen_state)
    return WorldModel(cdit, autoencoder, device="cpu", name=UNTRAINED_NAME)


def image_size_of(wm: WorldModel) -> int:
    return int(getattr(wm.autoencoder, "image_size", 64))


def model_card(wm: WorldModel, source: str, trained: bool, extra: dict | None = None,
               architecture: str | None = None) -> dict:
    """The card of a loaded model: its config and what the caller knows of it (``extra``: the manifest and the
    metrics of a shipped one), and the human card read from those (``server.card.describe``)."""
    from server.card import describe
    params = sum(p.numel() for p in wm.cdit.parameters())
    card = {
        "name": wm.name, "source": source, "trained": trained,
        "warning": None if trained else "UNTRAINED: random weights; the imagined frames are meaningless.",
        "config": {
            "model": architecture, "autoencoder": type(wm.autoencoder).__name__,
            "cdit_params": params, "context_size": wm.context_size, "image_size": image_size_of(wm),
            "latent_size": int(wm.cdit.input_size), "latent_channels": int(wm.cdit.in_channels),
            "hidden_size": int(wm.cdit.hidden_size), "depth": len(wm.cdit.blocks),
            "metric_waypoint_spacing": wm.spacing, "use_actions": wm.use_actions,
            "diffusion": dict(wm.diffusion_kwargs), "device": str(wm.device),
        },
    }
    card.update(extra or {})
    card.update(describe(card))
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
    from nwm.checkpoints import CheckpointError, validate_name
    if name == UNTRAINED_NAME:
        wm = untrained_world_model()
        return wm, model_card(wm, "untrained", False, architecture=UNTRAINED_ARCH)
    validate_name(name)
    try:
        wm = WorldModel.from_shipped(name, device=device)
    except (CheckpointError, FileNotFoundError, KeyError) as e:
        raise ModelUnavailable(str(e)) from None
    extra = shipped_extra(name)
    arch = (((extra.get("manifest") or {}).get("components") or {}).get("world_model") or {}).get("config") or {}
    return wm, model_card(wm, "shipped", True, extra, architecture=arch.get("model"))


MAX_METRICS_BYTES = 512 << 10


def shipped_extra(name: str) -> dict:
    """What the manifest says of a shipped model, and its metrics (checkpoints/<name>/metrics.json)."""
    import json

    from nwm.checkpoints import MANIFEST, read_manifest
    try:
        entry = read_manifest()["models"].get(name, {})
    except Exception:  # noqa: BLE001 - a broken manifest must not break the card
        return {"manifest": {}, "metrics": None}
    metrics = None
    rel = entry.get("metrics") or f"{name}/metrics.json"
    path = (MANIFEST.parent / rel).resolve()
    if path.is_file() and MANIFEST.parent.resolve() in path.parents and path.stat().st_size <= MAX_METRICS_BYTES:
        try:
            metrics = json.loads(path.read_text())
        except (OSError, ValueError):
            metrics = None
    return {"manifest": entry, "metrics": metrics, "metrics_summary": summarise_metrics(metrics)}


def summarise_metrics(metrics) -> list[dict]:
    """Flat (name, value) rows of the numbers in an eval.json, for a model card table (at most 60)."""
    rows: list[dict] = []

    def walk(prefix, v, depth=0):
        if len(rows) >= 60 or depth > 4:
            return
        if isinstance(v, bool):
            return
        if isinstance(v, (int, float)):
            rows.append({"name": prefix, "value": round(float(v), 4)})
        elif isinstance(v, dict):
            for k, x in v.items():
                walk(f"{prefix}.{k}" if prefix else str(k), x, depth + 1)
    if isinstance(metrics, dict):
        walk("", metrics)
    return rows


def card_of(name: str, current: dict | None = None, loaded: dict | None = None) -> dict:
    """A model card without loading the model: the hosted or a kept one's full card, else the manifest's."""
    if current and current.get("name") == name:
        return current
    if loaded and name in loaded:
        return loaded[name]
    from server.card import describe
    if name == UNTRAINED_NAME:
        card = {"name": name, "source": "untrained", "trained": False, "loaded": False,
                "warning": "UNTRAINED: random weights; the imagined frames are meaningless.",
                "config": {"model": UNTRAINED_ARCH, "autoencoder": "TinyAutoencoder", "context_size": 4,
                           "image_size": 64, "latent_size": 16}}
        return {**card, **describe(card)}
    from nwm.checkpoints import shipped_names
    if name not in shipped_names():
        raise ModelUnavailable(f"No model named {name!r}.")
    extra = shipped_extra(name)
    entry = extra["manifest"]
    config = {k: comp.get("config") for k, comp in (entry.get("components") or {}).items() if isinstance(comp, dict)}
    card = {"name": name, "source": "shipped", "trained": True, "loaded": False, "config": config, **extra}
    return {**card, **describe(card)}


def _default_make_sd_vae(path):
    """The SD-VAE from a local folder (nwm.models.autoencoder.SDVAE)."""
    from nwm.models.autoencoder import SDVAE
    return SDVAE(path)


make_sd_vae = _default_make_sd_vae   # tests replace this with a stand-in of the same interface


def check_official(settings, need_diffusers: bool = True) -> None:
    """The checks of ``--official PATH --sd-vae DIR`` (files present, the checkpoint of --official-model's size,
    diffusers installed: ``nwm.official.check_official``), each failing with one line that says what to do."""
    from nwm.checkpoints import CheckpointError
    from nwm.official import check_official as check_files
    try:
        check_files(settings.official, settings.sd_vae, settings.official_model,
                    need_diffusers=need_diffusers and make_sd_vae is _default_make_sd_vae)
    except CheckpointError as e:
        raise ModelUnavailable(str(e)) from None


def load_official(settings, device=None) -> tuple[WorldModel, dict]:
    """An official ``.pth.tar`` (args Namespace, ``ema``/``model``, ``_orig_mod.`` prefixes) with the SD-VAE."""
    from pathlib import Path

    from nwm.checkpoints import CheckpointError
    from nwm.official import load_official as load
    check_official(settings, need_diffusers=False)
    path, vae_dir = Path(settings.official), Path(settings.sd_vae)
    try:
        vae = make_sd_vae(vae_dir)
    except (RuntimeError, ImportError) as e:
        raise ModelUnavailable(f"Cannot load the SD-VAE: {e}") from None
    except (OSError, ValueError) as e:
        raise ModelUnavailable(f"Cannot load the SD-VAE from {vae_dir}: {e}") from None
    try:
        wm = load(path, vae_dir, settings.official_model, autoencoder=vae, device=device)
    except CheckpointError as e:
        raise ModelUnavailable(f"Cannot load --official {path}: {e}") from None
    return wm, model_card(wm, "official", True, {"path": str(path), "sd_vae": str(vae_dir),
                                                 "official_model": settings.official_model},
                          architecture=settings.official_model)


def load_world_model(settings) -> tuple[WorldModel, dict]:
    from nwm.checkpoints import CheckpointError, default_shipped, shipped_names
    device = None if settings.device == "auto" else settings.device
    if getattr(settings, "official", None):
        return load_official(settings, device)
    if settings.checkpoint:
        try:
            wm = WorldModel.from_checkpoint(settings.checkpoint, device=device)
        except (CheckpointError, FileNotFoundError, ValueError) as e:
            raise ModelUnavailable(f"Cannot load --checkpoint {settings.checkpoint}: {e}") from None
        except KeyError as e:   # a config without an entry the model needs (a hand-edited or foreign file)
            raise ModelUnavailable(f"Cannot load --checkpoint {settings.checkpoint}: its config lacks entry {e}, "
                                   f"which a model of this code needs.") from None
        except (TypeError, AttributeError) as e:   # a config of the wrong types (a hand-edited or foreign file)
            raise ModelUnavailable(f"Cannot load --checkpoint {settings.checkpoint}: its config does not describe a "
                                   f"model this code can build ({type(e).__name__}: {e}).") from None
        # from_checkpoint names a model without a name of its own after its architecture (the config's model)
        return wm, model_card(wm, "checkpoint", True, {"path": settings.checkpoint}, architecture=wm.name)
    if settings.shipped:
        return load_named(settings.shipped, device or "cpu")
    if settings.untrained:
        return load_named(UNTRAINED_NAME)
    if shipped_names():
        return load_named(default_shipped(), device or "cpu")
    raise ModelUnavailable("No shipped model yet (checkpoints/manifest.json is absent): pass --checkpoint PATH, "
                           "--shipped NAME, or --untrained for a random-weights development model.")
