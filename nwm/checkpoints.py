"""Checkpoints: safe loading and saving in the official layout, and the registry of shipped ones.

Official files (``facebook/nwm``, train.py) are dicts with ``model``, ``ema``, ``opt``, ``args`` (an
``argparse.Namespace``), ``epoch``, ``train_steps`` and sometimes ``scaler``. They are loaded with
``torch.load(weights_only=True)`` and an allow-list of exactly what such files need; anything else is
refused before it can run. Ours add ``config``, a plain dict that says how to rebuild the model.
"""
from __future__ import annotations

import argparse
import hashlib
import io
import json
import pickle
import re
import warnings
import zipfile
from dataclasses import dataclass, field, fields
from pathlib import Path

import torch

from nwm.fileio import atomic_write_bytes

REPO_ROOT = Path(__file__).resolve().parent.parent
SHIPPED_DIR = REPO_ROOT / "checkpoints"
MANIFEST = SHIPPED_DIR / "manifest.json"
_PREFIXES = ("_orig_mod.", "module.")  # torch.compile and DDP wrappers
SAFE_GLOBALS = [argparse.Namespace]
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"  # shipped models and datasets: ids, never paths
_NAME = re.compile(NAME_PATTERN)


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used, with a sentence that says why and what to do."""


@dataclass(frozen=True)
class CheckpointConfig:
    """The config a world-model checkpoint of ours carries (``config``): what rebuilds the model for inference.
    ``nwm.train.world_model.checkpoint_config`` writes it; files from before a field existed lack it, and its
    default is what those files meant."""
    model: str = "CDiT-XL/2"
    context_size: int = 4
    latent_size: int = 28
    latent_channels: int = 4
    context_noise_embedding: bool = False
    rollout_context_noise: float = 0.0
    image_size: int | None = None
    metric_waypoint_spacing: float | None = 0.25   # the training split's, set once the data is opened
    diffusion: dict = field(default_factory=dict)   # create_diffusion's kwargs as trained (e.g. predict_v)
    use_actions: bool = True
    autoencoder: dict | None = None                 # the autoencoder's config and the path of its file
    train_config: dict = field(default_factory=dict)   # the run's whole YAML

    @classmethod
    def read(cls, raw: dict) -> "CheckpointConfig":
        """From a checkpoint's ``config`` mapping; keys this class does not know are left (older runs' extras)."""
        return cls(**{f.name: raw[f.name] for f in fields(cls) if f.name in raw})

    @property
    def max_time_shift(self) -> int:
        """The largest time shift (frames) it was trained on: its data's ``max_offset`` (64, the official)."""
        return self.train_config.get("data", {}).get("max_offset", 64)


def load_checkpoint(path, map_location="cpu", mmap: bool = False) -> dict:
    """Load a checkpoint file safely (weights only, allow-listed globals). ``mmap``: map the tensors from the
    file rather than read them, so that looking at a multi-gigabyte file's keys and shapes costs little."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"No checkpoint file at {path}.")
    try:
        with torch.serialization.safe_globals(SAFE_GLOBALS), warnings.catch_warnings():
            # a bare pickle's protocol draws a warning on its way to the error below, which says it better
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            # torch maps only its zip format: an older file, or a bare pickle, is read whole
            ckpt = torch.load(path, map_location=map_location, weights_only=True,
                              mmap=mmap and zipfile.is_zipfile(path))
    except pickle.UnpicklingError as e:
        # torch's message: a boilerplate paragraph, then the reason ("... unsupported GLOBAL posix.system ...")
        lines = [line.strip() for line in str(e).splitlines() if line.strip()]
        reason = next((line for line in lines if "GLOBAL" in line or "Unsupported" in line), lines[0] if lines else "")
        if "GLOBAL" not in reason:  # no refused object: bytes that are not a pickle at all
            raise CheckpointError(f"{path} is not a readable PyTorch checkpoint (truncated or corrupt?): "
                                  f"{reason[:200]}") from None
        raise CheckpointError(
            f"Refusing to load {path}: it contains objects outside the allow-list of weights, tensors, "
            f"plain containers and argparse.Namespace ({reason[:200]}). "
            "Only load checkpoints from sources you trust, and re-save them as plain state dicts.") from None
    except Exception as e:  # torch raises RuntimeError, EOFError, KeyError, ... on truncated or random bytes
        raise CheckpointError(f"{path} is not a readable PyTorch checkpoint (truncated or corrupt?): "
                              f"{type(e).__name__}: {e}") from None
    if not isinstance(ckpt, dict):
        raise CheckpointError(f"{path} holds a {type(ckpt).__name__}, not a checkpoint dict.")
    return ckpt


def strip_prefixes(state_dict: dict) -> dict:
    """Remove ``_orig_mod.`` / ``module.`` prefixes left by torch.compile and DDP."""
    out = {}
    for key, value in state_dict.items():
        changed = True
        while changed:
            changed = False
            for prefix in _PREFIXES:
                if key.startswith(prefix):
                    key, changed = key[len(prefix):], True
        out[key] = value
    return out


def model_state_dict(ckpt: dict, use_ema: bool = True) -> dict:
    """The weights to use: ``ema`` for inference (official), else ``model``; a bare state dict as is."""
    if "ema" in ckpt or "model" in ckpt:
        key = "ema" if use_ema and "ema" in ckpt else "model"
        if key not in ckpt:
            raise CheckpointError(f"checkpoint has neither 'ema' nor 'model' weights (keys: {sorted(ckpt)})")
        state = ckpt[key]
    else:
        state = ckpt
    if not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError("the state dict holds values that are not tensors")
    return strip_prefixes(state)


def check_state_dict(model: torch.nn.Module, state_dict: dict, what: str = "model") -> None:
    """Raise a readable report unless ``state_dict`` matches ``model`` key for key and shape for shape."""
    expected = model.state_dict()
    missing = [k for k in expected if k not in state_dict]
    unexpected = [k for k in state_dict if k not in expected]
    mis_shaped = [f"{k}: checkpoint {tuple(state_dict[k].shape)} vs model {tuple(v.shape)}"
                  for k, v in expected.items() if k in state_dict and tuple(state_dict[k].shape) != tuple(v.shape)]
    if missing or unexpected or mis_shaped:
        lines = [f"The checkpoint does not fit this {what} ({type(model).__name__}):"]
        for title, items in (("missing", missing), ("unexpected", unexpected), ("wrong shape", mis_shaped)):
            if items:
                shown = "\n    ".join(items[:12]) + (f"\n    ... and {len(items) - 12} more" if len(items) > 12 else "")
                lines.append(f"  {len(items)} {title}:\n    {shown}")
        lines.append("Check that the model config (size, context, latent size) matches the checkpoint.")
        raise CheckpointError("\n".join(lines))


def load_into(model: torch.nn.Module, state_dict: dict, what: str = "model") -> torch.nn.Module:
    check_state_dict(model, state_dict, what)
    model.load_state_dict(state_dict, strict=True)
    return model


def load_autoencoder(path, device="cpu"):
    """One of our autoencoder checkpoints (EMA weights, config inside) -> (module in eval mode, its config)."""
    from nwm.models.autoencoder import build_autoencoder
    ckpt = load_checkpoint(path)
    if "autoencoder" not in (ckpt.get("config") or {}):
        raise CheckpointError(f"{path} is not an autoencoder checkpoint (its config names no autoencoder).")
    config = ckpt["config"]["autoencoder"]
    autoencoder = build_autoencoder(config)
    load_into(autoencoder, model_state_dict(ckpt, use_ema=True), "autoencoder")
    return autoencoder.to(device).eval(), config


def load_goal_distance(path, device="cpu"):
    """A goal-distance checkpoint (``nwm train goal-distance``; EMA weights, config inside) -> (module in eval
    mode, its checkpoint config: the model's and the sha256 of the autoencoder whose latents it reads)."""
    from nwm.models.goal_distance import GoalDistance
    ckpt = load_checkpoint(path)
    if "goal_distance" not in (ckpt.get("config") or {}):
        raise CheckpointError(f"{path} is not a goal-distance checkpoint (its config names no goal_distance).")
    model = GoalDistance(**ckpt["config"]["goal_distance"])
    load_into(model, model_state_dict(ckpt, use_ema=True), "goal distance")
    return model.to(device).eval(), ckpt["config"]


def atomic_torch_save(obj, path) -> None:
    """torch.save through an atomic write: never a torn checkpoint."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def save_checkpoint(path, *, model, ema=None, opt=None, config: dict | None = None, epoch: int = 0,
                    train_steps: int = 0, args: argparse.Namespace | None = None, **extra) -> None:
    """Save in the official layout (``model``, ``ema``, ``opt``, ``args``, ``epoch``, ``train_steps``)
    plus our plain-dict ``config``."""
    ckpt = {"model": strip_prefixes(model), "epoch": epoch, "train_steps": train_steps}
    if ema is not None:
        ckpt["ema"] = strip_prefixes(ema)
    if opt is not None:
        ckpt["opt"] = opt
    if args is not None:
        ckpt["args"] = args
    if config is not None:
        ckpt["config"] = json.loads(json.dumps(config))  # plain types only
    ckpt.update(extra)
    atomic_torch_save(ckpt, path)


def sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ------------------------------------------------------------------------- shipped checkpoints

def validate_name(name: str, what: str = "checkpoint") -> str:
    """Names are ids, never paths."""
    if not isinstance(name, str) or not _NAME.match(name) or ".." in name:
        raise CheckpointError(f"{what} name {name!r} is not valid: use letters, digits, '-', '_' and '.', "
                              "no slashes (names are ids, not paths).")
    return name


def read_manifest(manifest: Path = MANIFEST) -> dict:
    if not manifest.is_file():
        return {"models": {}}
    return json.loads(manifest.read_text())


def shipped_names(manifest: Path = MANIFEST) -> list[str]:
    return sorted(read_manifest(manifest)["models"])


def default_shipped(manifest: Path = MANIFEST) -> str:
    data = read_manifest(manifest)
    if not data.get("default"):
        raise CheckpointError("No shipped model yet: train one with `make checkpoints`, or pass a checkpoint path.")
    return data["default"]


SHIPPED_REF = "shipped:"   # a config's `from_checkpoint: shipped:embedded-ti/world_model`


def weights_file(ref) -> Path:
    """The checkpoint file a config names: a path, or ``shipped:NAME/COMPONENT``, a shipped model's component
    wherever the project is installed (a user's configs live beside their data, not in this repository)."""
    ref = str(ref)
    if not ref.startswith(SHIPPED_REF):
        return Path(ref)
    name, _, component = ref[len(SHIPPED_REF):].partition("/")
    components = resolve_shipped(name).get("components", {})
    if component not in components:
        raise CheckpointError(f"{ref}: the shipped model {name} has no component {component!r}; it has "
                              f"{', '.join(sorted(components))}.")
    return Path(components[component]["path"])


def resolve_shipped(name: str, manifest: Path = MANIFEST) -> dict:
    """The manifest entry of a shipped model, with its component paths made absolute and checked."""
    validate_name(name)
    models = read_manifest(manifest)["models"]
    if name not in models:
        raise CheckpointError(f"No shipped model named {name!r}; available: {sorted(models) or 'none'}.")
    entry = json.loads(json.dumps(models[name]))
    entry["name"] = name
    for component in entry.get("components", {}).values():
        component["path"] = str((manifest.parent / component["file"]).resolve())
    return entry
