"""Package trained models into ``checkpoints/<name>/`` with a manifest entry (``nwm train ship``).

Only inference weights travel (the EMA, no optimiser state), so the files stay small. The manifest names
each component, its config, the data it was trained on, its sha256 and the held-out metrics measured by
``nwm eval``.
"""
from __future__ import annotations

import json
from pathlib import Path

import torch

from nwm.checkpoints import (MANIFEST, CheckpointError, load_checkpoint, model_state_dict, read_manifest,
                             save_checkpoint, sha256, validate_name, weights_file)
from nwm.fileio import atomic_write_bytes


def _inference_copy(src: Path, dst: Path, config: dict, half: bool) -> dict:
    """The EMA weights of ``src`` as ``dst``; its manifest row. ``train_steps`` counts every step behind the
    weights: a fine-tune's own and those of the checkpoint it started from (``fine_tuned_from``)."""
    ckpt = load_checkpoint(src)
    ema = model_state_dict(ckpt, use_ema=True)
    if half:  # halves the file (history counts against the repository); loading casts back to fp32
        ema = {k: v.half() if v.is_floating_point() else v for k, v in ema.items()}
    own = int(ckpt.get("train_steps", 0))
    train_config = ckpt.get("config", {}).get("train_config", {})
    behind = steps_behind(train_config)
    steps = own + (behind or 0)
    save_checkpoint(dst, model=ema, config=config, train_steps=steps)  # EMA weights as "model"
    row = {"file": str(dst.relative_to(dst.parent.parent)), "sha256": sha256(dst), "dtype": "float16" if half else "float32",
           "train_steps": steps, "bytes": dst.stat().st_size}
    if train_config.get("from_checkpoint"):
        row["fine_tuned_from"] = {"checkpoint": str(train_config["from_checkpoint"]), "train_steps": behind,
                                  "fine_tune_steps": own}
    return row


def steps_behind(train_config: dict) -> int | None:
    """Training steps behind a run's starting weights: 0 from scratch; for a fine-tune its ``from_checkpoint``'s
    steps and, recursively, that one's parents'; None when one of them is no longer on disk. A shipped file
    (no ``ema``: the EMA travels as ``model``) already counts its whole lineage in ``train_steps``."""
    if not train_config.get("from_checkpoint"):
        return 0
    parent = weights_file(train_config["from_checkpoint"])
    if not parent.is_file():
        return None
    ckpt = load_checkpoint(parent)
    if "ema" not in ckpt:
        return int(ckpt.get("train_steps", 0))
    before = steps_behind(ckpt.get("config", {}).get("train_config", {}))
    return None if before is None else before + int(ckpt.get("train_steps", 0))


def ship(name: str, *, autoencoder: Path, world_model: Path | None, eval_json: Path | None = None,
         description: str | None = None, make_default: bool = True, half: bool = True,
         manifest: Path = MANIFEST) -> dict:
    """``half`` stores the world model's weights in float16 (evaluate the shipped files, not the run's);
    ``description`` None keeps the one already in the manifest (re-shipping with metrics keeps it).
    ``world_model`` None keeps the shipped world model (file and manifest row) and replaces only the
    autoencoder, which must keep the shipped one's encoder: the latents the world model was trained on."""
    validate_name(name)
    description = _kept_description(manifest, "models", name, description)
    out = manifest.parent / name
    out.mkdir(parents=True, exist_ok=True)
    ae_config = load_checkpoint(autoencoder)["config"]
    if world_model is None:
        kept = read_manifest(manifest).get("models", {}).get(name)
        if kept is None:
            raise CheckpointError(f"no shipped model {name!r} whose world model could be kept")
        wm_component, train_config = kept["components"]["world_model"], kept["train_config"]
        if sha256(out / "world_model.pt") != wm_component["sha256"]:
            raise CheckpointError(f"{out / 'world_model.pt'} is not the file the manifest ships as {name!r}")
        check_same_encoder(out / "autoencoder.pt", Path(autoencoder))  # before the new file replaces it
    else:
        wm_config = dict(load_checkpoint(world_model)["config"])
        train_config = wm_config.get("train_config", {})
        # The shipped world model names its autoencoder by the shipped file, not the training path.
        wm_config["autoencoder"] = {**ae_config["autoencoder"], "path": "autoencoder.pt"}
        wm_component = _inference_copy(Path(world_model), out / "world_model.pt", wm_config, half=half)
        wm_component["config"] = {k: v for k, v in wm_config.items() if k != "train_config"}
    ae_component = _inference_copy(Path(autoencoder), out / "autoencoder.pt", ae_config, half=False)
    entry = {
        "description": description,
        "components": {"autoencoder": {**ae_component, "config": ae_config["autoencoder"]},
                       "world_model": wm_component},
        "trained_on": train_config.get("data", {}),
        "train_config": train_config,
    }
    _register(manifest, "models", name, entry, eval_json, make_default=make_default)
    return entry


def check_same_encoder(shipped: Path, replacement: Path) -> None:
    """Refuse an autoencoder whose encoder (or latent scale) differs from the shipped one's."""
    old, new = (model_state_dict(load_checkpoint(p), use_ema=True) for p in (shipped, replacement))
    encoder = [k for k in old if k.startswith("encoder.") or k == "scale"]
    changed = [k for k in encoder if k not in new or not torch.equal(old[k], new[k])]
    if changed:
        raise CheckpointError(f"{replacement} changes the encoder of {shipped} ({changed[0]}, ...): the world "
                              "model was trained on that encoder's latents; ship a new world model with it")


def ship_policy(name: str, *, checkpoint: Path, eval_json: Path | None = None, description: str | None = None,
                half: bool = True, manifest: Path = MANIFEST) -> dict:
    """Package a trained NoMaD (EMA weights) as ``checkpoints/<name>/nomad.pt`` under the manifest's
    ``policies``; planning looks for the tiny one at ``checkpoints/nomad-tiny/nomad.pt``."""
    validate_name(name)
    description = _kept_description(manifest, "policies", name, description)
    out = manifest.parent / name
    out.mkdir(parents=True, exist_ok=True)
    config = dict(load_checkpoint(checkpoint)["config"])
    train_config = config.pop("train_config", {})
    component = _inference_copy(Path(checkpoint), out / "nomad.pt", config, half=half)
    entry = {"description": description, "components": {"policy": {**component, "config": config}},
             "trained_on": train_config.get("data", {}), "train_config": train_config}
    _register(manifest, "policies", name, entry, eval_json)
    return entry


def ship_goal_distance(name: str, *, checkpoint: Path, eval_json: Path | None = None,
                       manifest: Path = MANIFEST) -> dict:
    """Add a trained goal distance (EMA weights) to the shipped model ``name`` as ``goal_distance.pt``; it must
    read the latents of that model's autoencoder (the checkpoint names the autoencoder's sha256)."""
    data = read_manifest(manifest)
    entry = data.get("models", {}).get(name)
    if entry is None:
        raise CheckpointError(f"no shipped model {name!r} to add a goal distance to")
    config = load_checkpoint(checkpoint)["config"]
    if config.get("autoencoder_sha256") != entry["components"]["autoencoder"]["sha256"]:
        raise CheckpointError(f"{checkpoint} was trained on the latents of another autoencoder than {name!r}'s "
                              "(autoencoder sha256 differs): train it with that model's autoencoder.pt")
    component = _inference_copy(Path(checkpoint), manifest.parent / name / "goal_distance.pt", config, half=False)
    entry["components"]["goal_distance"] = {**component, "config": config["goal_distance"]}
    if eval_json is not None:
        entry["goal_distance_metrics"] = json.loads(Path(eval_json).read_text())
    data["models"][name] = entry
    atomic_write_bytes(manifest, json.dumps(data, indent=1).encode())
    return entry


def _kept_description(manifest: Path, section: str, name: str, description: str | None) -> str:
    """``description``, or when None the one ``name`` already has in the manifest's ``section`` (or "")."""
    if description is not None:
        return description
    return read_manifest(manifest).get(section, {}).get(name, {}).get("description", "")


def _register(manifest: Path, section: str, name: str, entry: dict, eval_json: Path | None,
              make_default: bool = False) -> None:
    """Ship ``eval_json`` as ``<name>/metrics.json`` (when given) and record ``entry`` in the manifest's
    ``section``; ``make_default`` (models only) also makes it the manifest's default."""
    if eval_json is not None:
        metrics = json.loads(Path(eval_json).read_text())
        atomic_write_bytes(manifest.parent / name / "metrics.json", json.dumps(metrics, indent=1).encode())
        entry["metrics"] = f"{name}/metrics.json"
    data = read_manifest(manifest)
    data.setdefault(section, {})[name] = entry
    if section == "models" and (make_default or not data.get("default")):
        data["default"] = name
    atomic_write_bytes(manifest, json.dumps(data, indent=1).encode())
