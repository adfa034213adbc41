"""Fine-tune the autoencoder's decoder on the world model's own rollouts; the encoder stays frozen.

Why: the decoder was trained on the latents of true frames only. A rollout's later predictions are uncertain,
and such a decoder renders each one as a single sharp guess, a whole uncertainty away from the truth; fed
back through decode -> re-encode, the image it draws also re-encodes to something other than what the model
predicted. Beside the reconstruction loss on true frames, this trains the decoder on predictions the world
model makes along true paths of the training maps, with both feedbacks:

- prediction: the decoded prediction against the true frame at its pose (what a predicted latent says of the
  scene, uncertainty included);
- cycle: re-encoding the decoded prediction gives the prediction back (so decode -> re-encode feeds the
  model what it predicted).

The encoder, and with it the latent space the world model was trained in, does not change: the world model
needs no retraining, and ``scale`` is kept. A departure from the official recipe (which decodes with the
SD-VAE's decoder as trained), named and measured in docs/results/decoder_fine_tune.json; the autoencoder it
starts from is the official-style baseline.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from nwm.checkpoints import load_autoencoder, sha256
from nwm.data.datasets import RolloutEvalDataset, TrajectorySplit, collate
from nwm.data.transforms import images_to_tensor, tensor_to_images
from nwm.metrics.image import psnr
from nwm.models.autoencoder import reconstruction_loss
from nwm.train.autoencoder import AutoencoderTrainConfig, all_frames, reconstruction_psnr
from nwm.train.common import Run, Trainer, command_line, keyed_cache, open_split, start_run, train_loop
from nwm.train.config import RunConfig, parse_config
from nwm.world_model import FEEDBACK_MODES, WorldModel


@dataclass(frozen=True, kw_only=True)
class PredictionsConfig:
    """The rollouts the decoder learns from: along true paths, as nwm eval's."""
    n_rollouts: int                  # windows of the training maps
    n_val_rollouts: int              # windows of the test split's maps, for the log's test_prediction_psnr
    steps: int = 16
    fps: int = 4
    feedback: tuple[str, ...] = FEEDBACK_MODES   # each window is rolled out with every one of these
    batch_size: int = 32
    precision: str = "auto"          # the world model's inference precision
    seed: int = 0


@dataclass(frozen=True, kw_only=True)
class DecoderTrainConfig(AutoencoderTrainConfig):
    # the autoencoder's recipe, for a short fine-tune of trained weights: a shorter warm-up, and a fast
    # EMA from the start (there is no random initialisation to forget)
    warmup: int = 50
    ema_decay: float = 0.99
    ema_warmup: bool = False
    prediction_weight: float         # decoded prediction vs the true frame at its pose
    cycle_weight: float              # re-encoded decoded prediction vs the prediction


@dataclass(frozen=True, kw_only=True)
class DecoderConfig(RunConfig):
    from_checkpoint: str             # the autoencoder the world model was trained with
    world_model: str                 # whose rollouts the decoder learns to decode
    predictions: PredictionsConfig
    train: DecoderTrainConfig


class Predictions:
    """The world model's rollout predictions with the true frames at their poses, flattened over steps:
    latents (M, C, h, w) float16, targets (M, H, W, 3) uint8."""

    def __init__(self, latents: torch.Tensor, targets: np.ndarray):
        self.latents, self.targets = latents, targets

    def __len__(self) -> int:
        return len(self.latents)

    def batch(self, idx) -> tuple[torch.Tensor, torch.Tensor]:
        """Latents (B, C, h, w) float32 and targets (B, 3, H, W) in [-1, 1]."""
        return self.latents[idx].float(), images_to_tensor(self.targets[idx])


@torch.no_grad()
def collect_predictions(wm: WorldModel, split: TrajectorySplit, settings: PredictionsConfig, n_rollouts: int,
                        progress: bool = True) -> Predictions:
    """Rollouts of ``settings.steps`` at ``settings.fps`` from ``n_rollouts`` windows of ``split``, each with
    every feedback mode in ``settings.feedback``, with the default sampler."""
    ds = RolloutEvalDataset(split, fps=settings.fps, steps=settings.steps, n=n_rollouts, seed=settings.seed)
    sampler, batch_size, seed = wm.sampler(), settings.batch_size, settings.seed
    latents, targets = [], []
    from tqdm.auto import tqdm
    bar = tqdm(total=len(ds) * len(settings.feedback), desc="world-model rollouts", disable=not progress)
    for feedback in settings.feedback:
        for start in range(0, len(ds), batch_size):
            batch = collate(ds, range(start, min(len(ds), start + batch_size)))
            out = wm.rollout(wm.encode(batch["context"]), batch["frame_steps"], sampler, seed=seed + start,
                             time_skip=ds.stride, feedback=feedback)
            latents.append(out.latents.flatten(0, 1).half().cpu())
            targets.append(tensor_to_images(batch["targets"].flatten(0, 1)))
            bar.update(len(batch["context"]))
    bar.close()
    return Predictions(torch.cat(latents), np.concatenate(targets))


def cached_predictions(path: Path, key: str, make) -> Predictions:
    """``make()``'s predictions, stored at ``path`` under ``key`` (the world model's and settings' identity)."""
    def stored():
        preds = make()
        return {"latents": preds.latents, "targets": torch.from_numpy(preds.targets)}
    contents = keyed_cache(path, key, stored)
    return Predictions(contents["latents"], contents["targets"].numpy())


def decoder_losses(autoencoder, real: torch.Tensor, predicted: torch.Tensor, predicted_truth: torch.Tensor,
                   bf16: bool = False) -> dict[str, torch.Tensor]:
    """The three terms on a batch: true frames ``real`` (B, 3, H, W) in [-1, 1]; the world model's scaled
    latents ``predicted`` (B', C, h, w) and the true frames at their poses. Gradients reach only the decoder."""
    scale = autoencoder.scale_factor
    autocast = lambda: torch.autocast(real.device.type, dtype=torch.bfloat16, enabled=bf16)
    with autocast():
        with torch.no_grad():
            real_latents = autoencoder.encode_unscaled(real)
        reconstruction = autoencoder.decode_unscaled(real_latents)
        decoded = autoencoder.decode_unscaled(predicted / scale)
        re_encoded = autoencoder.encode_unscaled(decoded.clamp(-1, 1)) * scale  # what decode feedback feeds back
    return {"reconstruction": reconstruction_loss(reconstruction.float(), real),
            "prediction": reconstruction_loss(decoded.float(), predicted_truth),
            "cycle": F.mse_loss(re_encoded.float(), predicted)}


@torch.no_grad()
def prediction_psnr(autoencoder, preds: Predictions, device, batch: int = 512) -> float:
    """Mean PSNR of the decoded predictions against the true frames (the test split's: ``test_prediction_psnr``)."""
    scores = []
    for start in range(0, len(preds), batch):
        z, x = preds.batch(slice(start, start + batch))
        scores.append(psnr(autoencoder.decode(z.to(device)), x.to(device)))
    return float(torch.cat(scores).mean())


class DecoderTrainer(Trainer):
    """The decoder alone, on true frames and the world model's predictions; the encoder stays frozen."""
    desc = "fine-tune decoder"

    def __init__(self, config: DecoderConfig, raw: dict, run: Run, progress: bool = True):
        self.config, self.raw, self.run, pc = config, raw, run, config.predictions
        self.model, self.ae_config = load_autoencoder(config.from_checkpoint, run.device)
        wm = WorldModel.from_checkpoint(config.world_model, autoencoder=copy.deepcopy(self.model),
                                        device=run.device, precision=pc.precision)
        train_split, test_split = open_split(config.data, "train"), open_split(config.data, "test")
        # the YAML's own entries, as the key has always read them: a default added later keeps the caches
        key = f"{sha256(config.world_model)}:{sha256(config.from_checkpoint)}:{sorted(raw['predictions'].items())}"
        predictions = lambda split, n: lambda: collect_predictions(wm, split, pc, n, progress)
        self.predictions = cached_predictions(config.run_dir / "predictions_train.pt", key,
                                              predictions(train_split, pc.n_rollouts))
        self.test_predictions = cached_predictions(config.run_dir / "predictions_test.pt", key,
                                                   predictions(test_split, pc.n_val_rollouts))
        self.frames, self.test_frames = all_frames(train_split), all_frames(test_split)[::7]
        self.model.requires_grad_(False).decoder.requires_grad_(True)
        self.model.train()
        self.ema = copy.deepcopy(self.model).requires_grad_(False).eval()
        tc = config.train
        self.weights = {"reconstruction": 1.0, "prediction": tc.prediction_weight, "cycle": tc.cycle_weight}

    def parameters(self):
        return self.model.decoder.parameters()

    def averaged(self):
        # the decoder only: averaging the frozen encoder with itself would still move it by rounding
        return self.ema.decoder, self.model.decoder

    def begin(self, step: int) -> None:
        self.rng = np.random.default_rng(self.config.train.seed + step)

    def loss(self, step: int):
        batch_size, device = self.config.train.batch_size, self.run.device
        real = images_to_tensor(self.frames[self.rng.integers(0, len(self.frames), batch_size)]).to(device)
        predicted, truth = self.predictions.batch(self.rng.integers(0, len(self.predictions), batch_size))
        terms = decoder_losses(self.model, real, predicted.to(device), truth.to(device), bf16=self.run.bf16)
        loss = sum(self.weights[name] * value for name, value in terms.items())
        return loss, {f"{name}_loss": value.item() for name, value in terms.items()}

    def evaluate(self) -> dict[str, float]:
        return {"test_psnr": reconstruction_psnr(self.ema, self.test_frames, self.run.device),
                "test_prediction_psnr": prediction_psnr(self.ema, self.test_predictions, self.run.device)}

    def checkpoint_config(self) -> dict:
        return {"autoencoder": self.ae_config, "train_config": self.raw}


def train(config: dict, max_steps: int | None = None, progress: bool = True) -> Path:
    typed = parse_config(config, DecoderConfig)
    run = start_run(typed)
    return train_loop(DecoderTrainer(typed, config, run, progress), run, typed.train, max_steps, progress)


def main(argv=None):
    command_line(train, "Fine-tune the autoencoder's decoder on the world model's rollouts.", argv)


if __name__ == "__main__":
    main()
