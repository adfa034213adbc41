"""What every training loop shares: :func:`train_loop` (the step loop, LR schedule, clipping, EMA, JSONL log,
test-split evaluation, checkpoints and resume) that each trainer drives through a :class:`Trainer`, plus
distributed set-up, config loading and overrides, and disk caches."""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from nwm import precision
from nwm.data.datasets import TrajectorySplit
from nwm.data.source import DataSource
from nwm.fileio import atomic_write_bytes
from nwm.train.config import DataConfig, RunConfig, TrainConfig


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


@dataclass
class Run:
    """Where a training run writes and what it runs on, with the precision chosen for it and why."""
    dir: Path
    device: torch.device
    dist: DistInfo
    log: "JsonlLog"
    bf16: bool
    bf16_why: str

    @property
    def latest(self) -> Path:
        return self.dir / "checkpoints" / "latest.pt"

    def autocast(self):
        """bf16 autocast when the run chose it (the trainers keep their losses in fp32 outside it)."""
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16)


def open_split(data: DataConfig, split: str, preload: bool = True) -> TrajectorySplit:
    """The ``split`` ("train" or "test") of a config's dataset."""
    source = DataSource.from_options(data.root, data.splits, data.dataset_name, data.data_config)
    return source.open_split(split, split_dir=getattr(data, f"{split}_split"), image_size=data.image_size,
                             preload=preload)


def start_run(config: RunConfig, distributed: bool = False) -> Run:
    """Threads, device (one GPU per rank under torchrun when ``distributed``), log and precision of a run;
    ``train.bf16`` true | false | "auto" is resolved here, once, and said (printed and logged)."""
    crowded = crowded_threads(config.train.threads or 1, os.getloadavg()[0], os.cpu_count() or 1)
    if crowded:
        print(f"warning: {crowded}")
    set_threads(config.train.threads)
    device = pick_device(config.train.device)
    info = init_distributed(device) if distributed else DistInfo()
    if distributed and device.type == "cuda":
        device = torch.device("cuda", info.local_rank)
        torch.cuda.set_device(device)
    bf16, why = run_precision(config.run_dir, config.train.bf16, device, write=info.is_main)
    if info.is_main:
        print(f"training in {'bf16' if bf16 else 'fp32'}: {why}")
    return Run(config.run_dir, device, info, JsonlLog(config.run_dir / "log.jsonl", enabled=info.is_main), bf16, why)


def run_precision(run_dir: Path, asked, device: torch.device, write: bool = True) -> tuple[bool, str]:
    """bf16 or not for a run, and why: "auto" measures once, at the run's first start, and the choice is kept in
    ``<run>/precision.json`` for every resume (a probe near its threshold flipped between resumes of one run)."""
    kept = Path(run_dir) / "precision.json"
    if asked == "auto" and kept.is_file():
        chosen = json.loads(kept.read_text())
        if chosen.get("device") == device.type:
            return bool(chosen["bf16"]), f"kept from the run's first start ({chosen['why']})"
    bf16, why = precision.resolve_bf16(asked, device)
    if asked == "auto" and write:
        atomic_write_bytes(kept, json.dumps({"bf16": bf16, "why": why, "device": device.type}).encode())
    return bf16, why


class Trainer:
    """What :func:`train_loop` asks of one model's training: its modules, a step's loss, its test-split
    metrics and checkpoint config. The loop owns everything else."""
    desc = "train"                                  # the progress bar's label
    model: torch.nn.Module                          # the trained weights (checkpoint "model")
    ema: torch.nn.Module                            # their average (checkpoint "ema")
    generator: torch.Generator | None = None        # the batch generator, checkpointed as "rng" when there is one

    def parameters(self):
        """What the optimiser trains."""
        return self.model.parameters()

    def averaged(self) -> tuple[torch.nn.Module, torch.nn.Module]:
        """(EMA module, trained module) pairs the EMA averages."""
        return self.ema, self.model

    def load_state(self, module: torch.nn.Module, state: dict) -> None:
        module.load_state_dict(state)

    def start_from(self, path, what: str, keep_fresh: str | None = None) -> None:
        """A fine-tune's first weights: another run's (or a shipped file's) EMA, into the model and its EMA;
        parameters under the prefix ``keep_fresh`` that the checkpoint lacks keep their initialisation."""
        from nwm.checkpoints import load_checkpoint, load_into, model_state_dict, weights_file
        state = model_state_dict(load_checkpoint(weights_file(path)), use_ema=True)
        if keep_fresh:
            fresh = {k: v for k, v in self.model.state_dict().items() if k.startswith(keep_fresh)}
            state = {**fresh, **state}
        load_into(self.model, state, what)
        self.ema.load_state_dict(self.model.state_dict())

    def begin(self, step: int) -> None:
        """Called once the run has resumed at ``step`` (0: a fresh start), before its first step."""

    def loss(self, step: int) -> tuple[torch.Tensor, dict[str, float]]:
        """Step ``step``'s loss to minimise, and the terms to log beside it."""
        raise NotImplementedError

    def evaluate(self) -> dict[str, float]:
        """Metrics of the EMA weights on the test split, logged every ``train.val_every`` steps."""
        return {}

    def said(self, record: dict) -> str | None:
        """What a person watching should read of an evaluation's ``record``, in words (printed, not logged)."""
        return None

    def checkpoint_config(self) -> dict:
        """The checkpoint's plain-dict ``config``, after any last touch the weights need before saving."""
        raise NotImplementedError

    def after_step(self, step: int) -> None:
        """Anything periodic beside the log and checkpoints (sample images), on the main process."""


def train_loop(trainer: Trainer, run: Run, train: TrainConfig, max_steps: int | None = None,
               progress: bool = True) -> Path:
    """Train (or resume from ``latest.pt``) to the stop step: AdamW on the LR schedule, gradient clipping,
    EMA, a JSONL record every ``log_every`` steps (test-split metrics every ``val_every``), a checkpoint
    every ``ckpt_every``; the stop step is logged, evaluated and checkpointed too. Returns ``latest.pt``."""
    from tqdm.auto import tqdm
    opt = torch.optim.AdamW(trainer.parameters(), lr=train.lr, weight_decay=train.weight_decay)
    step = resume(run.latest, run.log, trainer, opt, verbose=run.dist.is_main)
    trainer.begin(step)
    stop = stop_step(step, train, max_steps)
    bar = tqdm(total=stop, initial=step, desc=trainer.desc, disable=not (progress and run.dist.is_main))
    window = LossWindow()
    said = {"bf16": run.bf16, "bf16_why": run.bf16_why}  # with the session's first record only
    while step < stop:
        lr = lr_at(step, train)
        for group in opt.param_groups:
            group["lr"] = lr
        loss, terms = trainer.loss(step)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = (None if train.grad_clip is None
                     else torch.nn.utils.clip_grad_norm_(trainer.parameters(), train.grad_clip))
        opt.step()
        step += 1
        update_ema(*trainer.averaged(), ema_decay_at(step, train))
        window.add(loss.item(), terms)
        bar.update(1)
        if not run.dist.is_main:
            continue
        if step % train.log_every == 0 or step == stop:
            record = {"step": step, **window.means(), "lr": lr}
            if grad_norm is not None:
                record["grad_norm"] = float(grad_norm)
            if step % train.val_every == 0 or step == stop:
                record.update(trainer.evaluate())
                words = trainer.said(record)
                if words:
                    bar.write(words)
            run.log.write(**record, **said)
            said = {}
            bar.set_postfix(loss=f"{record['loss']:.4f}")
        if step % train.ckpt_every == 0 or step == stop:
            save(run, trainer, opt, step, train.keep_every)
        trainer.after_step(step)
    bar.close()
    return run.latest


class LossWindow:
    """The loss and its terms since the last log record: their means and the seconds a step took."""

    def __init__(self):
        self.rows, self.since = [], time.time()

    def add(self, loss: float, terms: dict[str, float]) -> None:
        self.rows.append({"loss": loss, **terms})

    def means(self) -> dict[str, float]:
        """The window's means, then a fresh window."""
        now = time.time()
        out = {key: float(np.mean([row[key] for row in self.rows])) for key in self.rows[0]}
        out["sec_per_step"] = (now - self.since) / len(self.rows)
        self.rows, self.since = [], now
        return out


def save(run: Run, trainer: Trainer, opt, step: int, keep_every: int | None = None) -> None:
    """``latest.pt`` (weights, EMA, optimiser, config, step, the batch generator's state) and, every
    ``keep_every`` steps, a numbered copy of the weights alone."""
    from nwm.checkpoints import save_checkpoint
    config = trainer.checkpoint_config()
    weights = dict(model=trainer.model.state_dict(), ema=trainer.ema.state_dict(), config=config, train_steps=step)
    rng = {} if trainer.generator is None else {"rng": trainer.generator.get_state()}
    save_checkpoint(run.latest, opt=opt.state_dict(), **weights, **rng)
    if keep_every and step % keep_every == 0:
        save_checkpoint(run.latest.parent / f"{step:07d}.pt", **weights)


def resume(latest: Path, log: "JsonlLog", trainer: Trainer, opt, verbose: bool = True) -> int:
    """Continue from ``latest`` when it exists, as the official train.py does: weights, EMA, optimiser and
    batch generator restored, the log cut back to the checkpoint's step. Returns that step (0: a fresh start)."""
    from nwm.checkpoints import load_checkpoint
    if not latest.is_file():
        return 0
    ckpt = load_checkpoint(latest)
    trainer.load_state(trainer.model, ckpt["model"])
    trainer.load_state(trainer.ema, ckpt["ema"])
    opt.load_state_dict(ckpt["opt"])
    step = int(ckpt["train_steps"])
    log.truncate_after(step)
    if trainer.generator is not None and "rng" in ckpt:
        trainer.generator.set_state(ckpt["rng"])
    if verbose:
        print(f"resumed from {latest} at step {step}")
    return step


def ema_decay_at(step: int, train: TrainConfig) -> float:
    """The EMA decay after optimiser step ``step`` (1, 2, ...). The official EMA keeps ``ema_decay`` from the
    start; ``ema_warmup`` ramps it as (1 + s) / (10 + s) over the s = step - 1 steps before, so a short
    run's average does not keep a large share of the random init (0.9999^2000 = 82 %); ``ema_power`` is
    diffusers' EMAModel warm-up, 1 - (1 + step)^-power, as NoMaD trains. Both capped at ``ema_decay``."""
    if train.ema_power is not None:
        return min(train.ema_decay, 1 - (1 + step) ** -train.ema_power)
    if train.ema_warmup:
        return min(train.ema_decay, step / (9 + step))
    return train.ema_decay


@torch.no_grad()
def update_ema(ema_model: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    ema_params = dict(ema_model.named_parameters())
    for name, param in model.named_parameters():
        ema_params[name].mul_(decay).add_(param.detach(), alpha=1 - decay)


def lr_at(step: int, train: TrainConfig) -> float:
    """``constant`` (official: no warm-up, no decay) or ``cosine`` (warm-up, then decay to 5 %)."""
    base_lr, warmup = train.lr, train.warmup
    if train.lr_schedule == "constant":
        return base_lr
    if step < warmup:
        return base_lr * (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, train.total_steps - warmup))
    return base_lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress)))


def stop_step(step: int, train: TrainConfig, max_steps: int | None = None) -> int:
    """Where a run resumed at ``step`` stops: the schedule's end (``total_steps``), or before it at
    ``train.stop_at`` (an absolute step, so a run re-launched past it does nothing) or ``max_steps`` on."""
    stop = min(train.total_steps, train.stop_at or train.total_steps)
    if max_steps:
        stop = min(stop, step + max_steps)
    return max(stop, step)


def load_config(path) -> dict:
    """A training config as read from YAML, with the file's name (``config_file``) for error messages;
    each trainer builds its typed config from it (:func:`nwm.train.config.parse_config`)."""
    import yaml
    config = yaml.safe_load(Path(path).read_text())
    if not isinstance(config, dict):
        raise ValueError(f"{path}: a training config is a YAML mapping (key: value lines)")
    return {**config, "config_file": str(path)}


def add_config_arguments(parser) -> None:
    """What every training command takes after its config: a step budget and config overrides."""
    parser.add_argument("--max-steps", type=int, default=None, help="stop after this many more steps (resumable)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config entry, e.g. --set diffusion.predict_v=false --set run_name=eps "
                             "(repeatable; the value is read as YAML)")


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
    """Pin torch's intra-op threads; on a busy 2-core box one thread is the safe choice (docs/design.md, Threads)."""
    if num_threads:
        torch.set_num_threads(int(num_threads))


def crowded_threads(threads: int, load: float, cores: int) -> str | None:
    """What to say when a run asks for more threads than the cores other jobs leave it (``load``: the 1-minute
    load average before it starts): a user's 2 threads beside another job ran 4.7x slower per step than 1."""
    free = cores - load
    if threads <= 1 or threads <= free + 0.5:
        return None
    return (f"train.threads={threads}, but other jobs already load {load:.1f} of this machine's {cores} cores: "
            "threads that share a core with another job wait on each other (2 threads beside one ran 4.7x slower "
            "per step than 1 here); --set train.threads=1 is likely faster until the machine is free")
