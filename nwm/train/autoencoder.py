"""Train the tiny autoencoder on a trajectory-folder dataset's frames.

Loss: MSE + L1 on image gradients (sharp wall edges). After training the latent scale is measured so
that scaled latents have unit variance (the role SD-VAE's 0.18215 plays), and stored in the weights.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from nwm.data.transforms import images_to_tensor
from nwm.metrics.image import psnr
from nwm.models.autoencoder import TinyAutoencoder, reconstruction_loss
from nwm.train.common import Run, Trainer, command_line, open_split, start_run, train_loop
from nwm.train.config import RunConfig, TrainConfig, parse_config


def all_frames(split) -> np.ndarray:
    return np.concatenate([split.frames.frames(n, range(split.length(n))) for n in split.names])


@torch.no_grad()
def measure_scale(ae: TinyAutoencoder, frames: np.ndarray, device, n: int = 2048, seed: int = 0) -> float:
    idx = np.random.default_rng(seed).choice(len(frames), min(n, len(frames)), replace=False)
    z = torch.cat([ae.encode_unscaled(images_to_tensor(frames[idx[i:i + 256]]).to(device))
                   for i in range(0, len(idx), 256)])
    return float(1.0 / z.float().std())


@torch.no_grad()
def reconstruction_psnr(ae, frames: np.ndarray, device, n: int = 512) -> float:
    """Mean PSNR of the round trip, scored as ``nwm eval`` scores the autoencoder's ceiling."""
    x = images_to_tensor(frames[:n]).to(device)
    return float(psnr(ae.decode(ae.encode(x)), x).mean())


@dataclass(frozen=True, kw_only=True)
class AutoencoderModelConfig:
    channels: tuple[int, ...] = (32, 64, 128)
    latent_channels: int = 4


@dataclass(frozen=True, kw_only=True)
class AutoencoderTrainConfig(TrainConfig):
    # a short run from scratch (1.5k steps): cosine with warm-up, no clipping, and a faster EMA that ramps
    # in, so that the average does not keep the random initialisation
    lr_schedule: str = "cosine"
    warmup: int = 100
    grad_clip: float | None = None
    ema_decay: float = 0.999
    ema_warmup: bool = True


@dataclass(frozen=True, kw_only=True)
class AutoencoderConfig(RunConfig):
    model: AutoencoderModelConfig = field(default_factory=AutoencoderModelConfig)
    train: AutoencoderTrainConfig
    from_checkpoint: str | None = None     # a fresh run starts from these (EMA) weights: a fine-tune


class AutoencoderTrainer(Trainer):
    """Random frames of the training split; the test split's every 7th frame scores the round trip."""
    desc = "train autoencoder"

    def __init__(self, config: AutoencoderConfig, run: Run):
        self.config, self.run = config, run
        self.frames = all_frames(open_split(config.data, "train"))
        self.test_frames = all_frames(open_split(config.data, "test"))[::7]
        self.model = TinyAutoencoder(config.data.image_size, config.model.channels,
                                     config.model.latent_channels).to(run.device)
        self.ema = copy.deepcopy(self.model).requires_grad_(False)

    def begin(self, step: int) -> None:
        if step == 0 and self.config.from_checkpoint:
            self.start_from(self.config.from_checkpoint, "autoencoder")
        self.rng = np.random.default_rng(self.config.train.seed + step)

    def loss(self, step: int):
        x = images_to_tensor(self.frames[self.rng.integers(0, len(self.frames), self.config.train.batch_size)])
        x = x.to(self.run.device)
        with self.run.autocast():
            recon = self.model.decode_unscaled(self.model.encode_unscaled(x))
        return reconstruction_loss(recon.float(), x), {}

    def evaluate(self) -> dict[str, float]:
        return {"test_psnr": reconstruction_psnr(self.ema, self.test_frames, self.run.device)}

    def checkpoint_config(self) -> dict:
        self.ema.scale.fill_(measure_scale(self.ema, self.frames, self.run.device))
        return {"autoencoder": self.ema.config()}


def train(config: dict, max_steps: int | None = None, progress: bool = True) -> Path:
    config = parse_config(config, AutoencoderConfig)
    run = start_run(config)
    return train_loop(AutoencoderTrainer(config, run), run, config.train, max_steps, progress)


def main(argv=None):
    command_line(train, "Train the tiny autoencoder.", argv)


if __name__ == "__main__":
    main()
