"""Server settings: one pydantic model, loadable from a YAML file (``nwm serve --config FILE``).

Every field has bounds. Binding anything but a loopback address requires an access token:
``Settings.check_access()`` refuses to start without one.
"""
from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Annotated, Literal, Optional

import yaml
from pydantic import BaseModel, ConfigDict, Field, StringConstraints, ValidationError, field_validator

from nwm.checkpoints import NAME_PATTERN, REPO_ROOT
from nwm.diffusion import DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS, SAMPLERS
from nwm.world_model import PRECISIONS
from server.schemas import MAX_SAMPLES


class SettingsError(ValueError):
    """A server configuration that cannot be used, with what to change."""


LOOPBACK_NAMES = {"127.0.0.1", "localhost", "::1"}


PathText = Annotated[str, StringConstraints(min_length=1, max_length=4096)]


class DatasetSpec(BaseModel):
    """Where a dataset lies, as the official repository lays it out or as the embedded world does: the data
    folder, the split folder (holding train/ and test/ with traj_names.txt; default <path>/splits), the
    dataset's section of the data config and the data_config.yaml (default <path>/data_config.yaml)."""
    model_config = ConfigDict(extra="forbid")

    path: PathText
    splits: Optional[PathText] = None
    dataset: Optional[Annotated[str, StringConstraints(pattern=NAME_PATTERN)]] = None
    data_config: Optional[PathText] = None

    def source(self):
        """The :class:`nwm.data.source.DataSource` these name (FileNotFoundError saying which is missing)."""
        from nwm.data.source import DataSource
        return DataSource.from_options(self.path, self.splits, self.dataset, self.data_config)


class Settings(BaseModel):
    model_config = ConfigDict(extra="forbid")

    host: str = Field("127.0.0.1", max_length=255, description="Bind address; anything but loopback needs a token.")
    port: int = Field(8000, ge=0, le=65535)
    token: Optional[str] = Field(None, min_length=16, max_length=256,
                                 description="Access token (required when binding a non-loopback address).")
    # Model: at most one of these; none = the shipped default when present, else refuse (or --untrained).
    checkpoint: Optional[str] = Field(None, max_length=4096, description="A checkpoint file path (operator-given).")
    shipped: Optional[str] = Field(None, max_length=64, description="A shipped model name (checkpoints/manifest.json).")
    untrained: bool = Field(False, description="Random-weights tiny model for tests and development.")
    official: Optional[str] = Field(None, max_length=4096, description="An official facebook/nwm checkpoint "
                                    "(.pth.tar); needs sd_vae.")
    sd_vae: Optional[str] = Field(None, max_length=4096, description="A local copy of stabilityai/sd-vae-ft-ema "
                                  "(a folder with config.json) for --official.")
    official_model: str = Field("CDiT-XL/2", pattern=r"^CDiT-[A-Za-z]{1,4}/[0-9]{1,2}$",
                                description="The CDiT size of the official checkpoint.")
    # Datasets usable as start frames and replays: name (an id) -> its data folder, or where its parts lie.
    datasets: dict[Annotated[str, StringConstraints(pattern=NAME_PATTERN)], DatasetSpec] = Field(
        default_factory=dict, max_length=32,
        description="name -> {path, splits, dataset, data_config} (names are ids; a bare folder is its path).")

    @field_validator("datasets", mode="before")
    @classmethod
    def _folder_is_a_path(cls, value):
        """``{name: folder}``, as configs have always said it, is ``{name: {path: folder}}``."""
        if isinstance(value, dict):
            return {k: {"path": v} if isinstance(v, str) else v for k, v in value.items()}
        return value
    device: Literal["cpu", "cuda", "auto"] = "cpu"
    compile: bool = Field(False, description="torch.compile the denoiser and decoder (about 2-3x faster here, "
                          "bench/results/levers.json): one graph per compile_batches size, built after the server is "
                          "ready, in the background (eager until then); `make serve` turns it on")
    precision: Literal[PRECISIONS] = Field("auto", description="auto: bf16 where it measured faster")
    compile_batches: list[Annotated[int, Field(ge=1, le=512)]] = Field(
        default_factory=lambda: [1, 2, 4], max_length=8,
        description="batch sizes compiled with compile on, in this order (batch 1: the drive and rollouts; 2 and 4: "
                    "rollouts with the hallucination meter's samples), "
                    "after the server is ready, in the background; a size runs eager until its graph is built, "
                    "and any size not listed always (1.3x slower at 16-32 on a 2-core AVX2 CPU; "
                    "docs/performance.md)")
    torch_threads: int = Field(1, ge=1, le=64, description="torch intra-op threads in the model worker "
                               "(1 by default: 2 threads ran 11-50x slower on a busy 2-core CPU).")
    # Queue and jobs
    queue_size: int = Field(8, ge=1, le=1024, description="Jobs waiting beyond the running one; more -> 503.")
    job_timeout_s: float = Field(300.0, gt=0, le=3600)
    retry_after_s: int = Field(5, ge=1, le=600)
    result_cache: int = Field(64, ge=1, le=10_000, description="Rollout results kept in memory.")
    # Defaults for requests
    default_sampler: Literal[SAMPLERS] = DEFAULT_SAMPLER_KIND
    default_sampler_steps: int = Field(DEFAULT_SAMPLER_STEPS, ge=2, le=1000,
                                       description="chosen by bench/bench_frontier.py on the shipped model")
    max_rollout_steps: int = Field(64, ge=1, le=512)
    max_samples: int = Field(16, ge=1, le=MAX_SAMPLES, description="Samples per step a request may ask for.")
    # Files
    data_dir: str = Field(str(REPO_ROOT / "runs" / "explorer"), max_length=4096)
    log_file: Optional[str] = Field(None, max_length=4096, description="Default: <data_dir>/server.log")
    max_upload_bytes: int = Field(4 << 20, ge=1024, le=64 << 20)
    max_upload_pixels: int = Field(4096 * 4096, ge=64 * 64, le=1 << 28)
    # Web
    cors_origins: list[Annotated[str, StringConstraints(min_length=1, max_length=512)]] = Field(
        default_factory=list, max_length=32, description="Closed by default.")
    viser: bool = Field(True, description="Start the viser scene (proxied under /viser/).")

    @classmethod
    def from_yaml(cls, path, **overrides) -> "Settings":
        path = Path(path)
        if not path.is_file():
            raise SettingsError(f"No server config file at {path}.")
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as e:
            raise SettingsError(f"{path} is not valid YAML: {e}") from None
        if not isinstance(data, dict):
            raise SettingsError(f"{path} must hold a mapping of settings, not {type(data).__name__}.")
        data.update({k: v for k, v in overrides.items() if v is not None})
        try:
            return cls(**data)
        except ValidationError as e:
            raise SettingsError(f"{path}: {e}") from None

    @property
    def is_loopback(self) -> bool:
        if self.host in LOOPBACK_NAMES:
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False

    def check_access(self) -> None:
        if not self.is_loopback and not self.token:
            raise SettingsError(
                f"Refusing to bind {self.host}: any address but 127.0.0.1 exposes the explorer, so it needs an "
                "access token. Pass --token (at least 16 characters, e.g. `python -c 'import secrets; "
                "print(secrets.token_urlsafe(24))'`) or bind 127.0.0.1.")

    @property
    def data_path(self) -> Path:
        return Path(self.data_dir)

    @property
    def log_path(self) -> Path:
        return Path(self.log_file) if self.log_file else self.data_path / "server.log"
