"""Typed training configs: each knob's default in one place, built from the YAML by :func:`parse_config`.

:class:`TrainConfig` holds every loop's shared ``train`` knobs with the official NWM recipe's defaults; a
trainer's subclass restates a default only where its recipe differs, saying why. A key no dataclass names is
refused with the key and the file, so a typo (``ema_decy``) never trains silently at the default.
"""
from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

Config = TypeVar("Config")


class ConfigError(ValueError):
    """A training config that names an unknown key, lacks a required one or holds a value of the wrong type."""


@dataclass(frozen=True, kw_only=True)
class DataConfig:
    """A trajectory-folder dataset (:class:`nwm.data.source.DataSource`'s options) and the frame size."""
    root: str                           # the data folder: <traj>/<i>.jpg, <traj>/traj_data.pkl
    image_size: int
    splits: str | None = None           # the folder holding train/ and test/ (default <root>/splits)
    train_split: str | None = None      # a train split folder elsewhere than <splits>/train
    test_split: str | None = None       # a test split folder elsewhere than <splits>/test
    data_config: str | None = None      # default <root>/data_config.yaml where it exists
    dataset_name: str | None = None     # the data config's section (needed when it has several)


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """The knobs :func:`nwm.train.common.train_loop` reads; defaults are the official NWM recipe's where it has one."""
    batch_size: int
    lr: float
    total_steps: int                    # the lr schedule's length
    stop_at: int | None = None          # an absolute step to stop at before total_steps (the schedule still runs to total)
    lr_schedule: str = "constant"       # or "cosine": warm-up, then decay to 5 %
    warmup: int = 0
    weight_decay: float = 0.0
    grad_clip: float | None = 10.0      # None: no clipping (and no grad_norm in the log)
    ema_decay: float = 0.9999           # the decay, or its cap while a warm-up below ramps it
    ema_warmup: bool = False            # decay ramped as (1 + s) / (10 + s) (s: steps before this one)
    ema_power: float | None = None      # decay ramped as 1 - (1 + n)^-power after n steps (diffusers EMAModel)
    bf16: bool | str = False            # true | false | "auto" (nwm.precision.resolve_bf16 decides)
    threads: int | None = 1             # torch intra-op threads; one is the safe choice on a busy 2-core box
    device: str | None = None           # None / "auto": CUDA when present
    seed: int = 0
    log_every: int = 50
    val_every: int = 500                # evaluate on the test split at this cadence (and at the stop step)
    ckpt_every: int = 250
    keep_every: int | None = None       # also keep a numbered copy of the weights every this many steps

    def __post_init__(self):
        if self.lr_schedule not in ("constant", "cosine"):
            raise ConfigError(f"train.lr_schedule must be 'constant' or 'cosine', got {self.lr_schedule!r}")
        if self.ema_warmup and self.ema_power is not None:
            raise ConfigError("train.ema_warmup and train.ema_power are two EMA warm-ups: set one of them")


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    """What every training config has: the run's name and folder, its data and its ``train`` knobs."""
    run_name: str
    results_dir: str = "runs"
    config_file: str | None = None      # the YAML it was read from (load_config sets it; errors name it)
    data: DataConfig
    train: TrainConfig

    @property
    def run_dir(self) -> Path:
        return Path(self.results_dir) / self.run_name


def parse_config(raw: dict, schema: type[Config]) -> Config:
    """``raw`` (a YAML config as a dict) as the ``schema`` dataclass, nested sections included; an unknown
    key, a missing required one or a value of the wrong type raises :class:`ConfigError` naming the key and
    the file (``raw["config_file"]``)."""
    try:
        return parse_section(raw, schema)
    except (ConfigError, TypeError) as error:
        raise ConfigError(f"{raw.get('config_file') or 'the config'}: {error}") from None


def parse_section(values: dict, schema: type[Config], where: str = "") -> Config:
    """One section (``where``: its dotted prefix, e.g. ``"train."``) as ``schema``; see :func:`parse_config`."""
    if not isinstance(values, dict):
        raise ConfigError(f"{where.rstrip('.') or 'the config'} must be a section (key: value lines), "
                          f"got {values!r}")
    fields = {f.name: f for f in dataclasses.fields(schema)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"unknown key {where}{unknown[0]} (known in {where.rstrip('.') or 'the top level'}: "
                          f"{', '.join(sorted(fields))})")
    hints = typing.get_type_hints(schema)
    kwargs = {}
    for name, value in values.items():
        hint = _section_schema(hints[name], value)
        if dataclasses.is_dataclass(hint):
            kwargs[name] = parse_section(value, hint, f"{where}{name}.")
        else:
            kwargs[name] = _checked(value, hint, f"{where}{name}")
    missing = [name for name, f in fields.items() if name not in kwargs and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ConfigError(f"missing key {where}{missing[0]}")
    return schema(**kwargs)


def _section_schema(hint, value):
    """A section's dataclass, also for an optional section (``Schema | None``) given as key: value lines."""
    if isinstance(hint, types.UnionType) and isinstance(value, dict):
        return next((o for o in typing.get_args(hint) if dataclasses.is_dataclass(o)), hint)
    return hint


def _checked(value, hint, key: str):
    """``value`` if it is a ``hint`` (an int is a float too; a list is a tuple), else ConfigError."""
    options = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
    for option in options:
        if option is type(None) and value is None:
            return None
        origin = typing.get_origin(option) or option
        if origin is tuple and isinstance(value, (list, tuple)):
            return tuple(value)
        if origin is float and isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if origin is int and isinstance(value, int) and not isinstance(value, bool):
            return value
        if origin in (bool, str, dict) and isinstance(value, origin):
            return value
    raise ConfigError(f"{key} must be {' or '.join(_type_name(o) for o in options)}, got {value!r}")


def _type_name(hint) -> str:
    return "null" if hint is type(None) else getattr(typing.get_origin(hint) or hint, "__name__", str(hint))
