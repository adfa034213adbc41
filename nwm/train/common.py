"""What every training loop shares: distributed set-up, EMA, LR schedule, JSONL log, resume, disk caches."""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist

from nwm.fileio import atomic_write_bytes


@dataclass
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(device: torch.device) -> DistInfo:
    """torchrun's environment -> a process group (gloo on CPU, NCCL on CUDA); else a single process."""
    if "RANK" not in os.environ or "WORLD_SIZE" not in os.environ:
        return DistInfo()
    info = DistInfo(int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"]), int(os.environ.get("LOCAL_RANK", 0)))
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return info


def pick_device(name: str | None) -> torch.device:
    if name in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def ema_decay_at(step: int, decay: float, warmup: bool) -> float:
    """The official EMA uses a constant decay; with ``warmup`` the decay ramps as (1 + s) / (10 + s), so a
    short run's average does not keep a large share of the random initialisation (0.9999^2000 = 82 %)."""
    return min(decay, (1 + step) / (10 + step)) if warmup else decay


@torch.no_grad()
def update_ema(ema_model: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    ema_params = dict(ema_model.named_parameters())
    for name, param in model.named_parameters():
        ema_params[name].mul_(decay).add_(param.detach(), alpha=1 - decay)


def load_config(path) -> dict:
    """A training config: every loop's has ``data`` and ``train``; each loop reads its own other sections."""
    import yaml
    config = yaml.safe_load(Path(path).read_text())
    for section in ("data", "train"):
        if section not in config:
            raise ValueError(f"{path}: missing section {section!r}")
    return config


def add_config_arguments(parser) -> None:
    """What every training command takes after its config: a step budget and config overrides."""
    parser.add_argument("--max-steps", type=int, default=None, help="stop after this many more steps (resumable)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config entry, e.g. --set diffusion.predict_v=false --set run_name=eps "
                             "(repeatable; the value is read as YAML)")


def stop_step(step: int, train_config: dict, max_steps: int | None = None) -> int:
    """Where a run resumed at ``step`` stops: the schedule's end (``total_steps``), or before it at
    ``train.stop_at`` (an absolute step, so a run re-launched past it does nothing) or ``max_steps`` on."""
    stop = min(train_config["total_steps"], train_config.get("stop_at") or train_config["total_steps"])
    if max_steps:
        stop = min(stop, step + max_steps)
    return max(stop, step)


def config_from_args(args) -> dict:
    return with_overrides(load_config(args.config), dict(parse_override(o) for o in args.overrides))


def command_line(train, description: str, argv=None) -> None:
    """``python -m nwm.train.<loop> CONFIG [--max-steps N] [--set KEY=VALUE]`` (what torchrun launches)."""
    import argparse
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("config", help="YAML config (see configs/)")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    train(config_from_args(args), max_steps=args.max_steps)


def resume(latest: Path, log: "JsonlLog", model, ema, opt, generator: torch.Generator | None = None,
           load_state=None, verbose: bool = True) -> int:
    """Continue from ``latest`` when it exists, as the official train.py does: weights, EMA, optimiser and
    data generator restored, the log cut back to the checkpoint's step. Returns that step (0: a fresh start).
    ``load_state(module, state_dict)`` defaults to ``module.load_state_dict``."""
    from nwm.checkpoints import load_checkpoint
    if not latest.is_file():
        return 0
    load_state = load_state or (lambda module, state: module.load_state_dict(state))
    ckpt = load_checkpoint(latest)
    load_state(model, ckpt["model"])
    load_state(ema, ckpt["ema"])
    opt.load_state_dict(ckpt["opt"])
    step = int(ckpt["train_steps"])
    log.truncate_after(step)
    if generator is not None and "rng" in ckpt:
        generator.set_state(ckpt["rng"])
    if verbose:
        print(f"resumed from {latest} at step {step}")
    return step


def keyed_cache(path: Path | None, key: str, make):
    """``make()``'s tensors (a dict), stored at ``path`` under ``key`` and read back while the key is the
    same, e.g. the identity of the weights and settings that made them (``path`` None: never stored)."""
    from nwm.checkpoints import atomic_torch_save
    if path is not None and path.is_file():
        stored = torch.load(path, weights_only=True)
        if stored.get("key") == key:
            return stored["contents"]
    contents = make()
    if path is not None:
        atomic_torch_save({"key": key, "contents": contents}, path)
    return contents


def with_overrides(config: dict, overrides: dict) -> dict:
    """A deep copy of ``config`` with dotted keys set (``{"diffusion.predict_v": False}``); a key's
    parent sections are made when missing, so an option the YAML leaves at its default can be set too."""
    import copy
    config = copy.deepcopy(config)
    for dotted, value in overrides.items():
        *parents, leaf = dotted.split(".")
        section = config
        for name in parents:
            section = section.setdefault(name, {})
            if not isinstance(section, dict):
                raise ValueError(f"cannot set {dotted!r}: {name!r} is not a section")
        section[leaf] = value
    return config


def parse_override(text: str) -> tuple[str, object]:
    """``"train.lr=8e-5"`` -> ``("train.lr", 8e-05)``: the value is read as YAML (booleans, lists), and a
    string that is a number becomes one (YAML 1.1 reads ``8e-5``, without a dot, as a string)."""
    import yaml
    key, sep, text_value = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"an override is KEY=VALUE with a dotted KEY, got {text!r}")
    value = yaml.safe_load(text_value)
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            pass
    return key.strip(), value


def lr_at(step: int, *, base_lr: float, total_steps: int, schedule: str, warmup: int) -> float:
    """``constant`` (official: no warm-up, no decay) or ``cosine`` (warm-up, then decay to 5 %)."""
    if schedule == "constant":
        return base_lr
    if schedule != "cosine":
        raise ValueError(f"unknown lr schedule {schedule!r} (use 'constant' or 'cosine')")
    if step < warmup:
        return base_lr * (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total_steps - warmup))
    return base_lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress)))


class JsonlLog:
    """Append-only JSON lines: one dict per event, with wall time."""

    def __init__(self, path: Path, enabled: bool = True):
        self.path, self.enabled = Path(path), enabled
        if enabled:
            self.path.parent.mkdir(parents=True, exist_ok=True)

    def truncate_after(self, step: int) -> None:
        """On resume: drop records past the checkpoint's step, which the resumed run will log again."""
        if self.enabled and self.path.is_file():
            kept = [r for r in read_jsonl(self.path) if r.get("step", 0) <= step]
            atomic_write_bytes(self.path, "".join(json.dumps(r) + "\n" for r in kept).encode())

    def write(self, **record) -> None:
        if self.enabled:
            record.setdefault("time", time.time())
            with open(self.path, "a") as f:
                f.write(json.dumps(record) + "\n")


def read_jsonl(path) -> list[dict]:
    rows = []
    for line in Path(path).read_text().splitlines():
        line = line.strip()
        if line:
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # a line torn by a kill -9 mid-write is skipped, not fatal
    return rows


def set_threads(num_threads: int | None) -> None:
    """Pin torch's intra-op threads; on a busy 2-core box one thread is the safe choice (cpu-budget §6)."""
    if num_threads:
        torch.set_num_threads(int(num_threads))
