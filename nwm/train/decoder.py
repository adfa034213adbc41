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
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from nwm.checkpoints import load_autoencoder, save_checkpoint, sha256
from nwm.data.datasets import RolloutEvalDataset, TrajectorySplit, collate
from nwm.data.transforms import images_to_tensor, tensor_to_images
from nwm.metrics.image import psnr
from nwm.models.autoencoder import reconstruction_loss
from nwm.train.autoencoder import all_frames, reconstruction_psnr
from nwm.train.common import (JsonlLog, command_line, ema_decay_at, keyed_cache, lr_at, pick_device, resume,
                              set_threads, stop_step, update_ema)
from nwm.train.world_model import open_split
from nwm.world_model import FEEDBACK_MODES, WorldModel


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
def collect_predictions(wm: WorldModel, split: TrajectorySplit, settings: dict, seed: int,
                        progress: bool = True) -> Predictions:
    """Rollouts of ``settings["steps"]`` at ``settings["fps"]`` from ``settings["n_rollouts"]`` windows of
    ``split``, each with every feedback mode in ``settings["feedback"]``, with the default sampler."""
    ds = RolloutEvalDataset(split, fps=settings.get("fps", 4), steps=settings.get("steps", 16),
                            n=settings["n_rollouts"], seed=seed)
    sampler, batch_size = wm.sampler(), settings.get("batch_size", 32)
    latents, targets = [], []
    from tqdm.auto import tqdm
    modes = settings.get("feedback", list(FEEDBACK_MODES))
    bar = tqdm(total=len(ds) * len(modes), desc="world-model rollouts", disable=not progress)
    for feedback in modes:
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
    """Mean PSNR of the decoded predictions against the true frames (held-out maps: ``val_prediction_psnr``)."""
    scores = []
    for start in range(0, len(preds), batch):
        z, x = preds.batch(slice(start, start + batch))
        scores.append(psnr(autoencoder.decode(z.to(device)), x.to(device)))
    return float(torch.cat(scores).mean())


def train(config: dict, max_steps: int | None = None, progress: bool = True) -> Path:
    tc, data, pc = config["train"], config["data"], config["predictions"]
    set_threads(tc.get("threads", 1))
    device = pick_device(tc.get("device"))
    run_dir = Path(config.get("results_dir", "runs")) / config["run_name"]
    latest = run_dir / "checkpoints" / "latest.pt"
    log = JsonlLog(run_dir / "log.jsonl")

    source = Path(config["from_checkpoint"])  # the autoencoder the world model was trained with
    ae, ae_config = load_autoencoder(source, device)
    wm = WorldModel.from_checkpoint(config["world_model"], autoencoder=copy.deepcopy(ae), device=device,
                                    precision=pc.get("precision", "auto"))
    train_split, val_split = open_split(data, "train"), open_split(data, "test")
    key = f"{sha256(config['world_model'])}:{sha256(source)}:{sorted(pc.items())}"
    preds = cached_predictions(run_dir / "predictions_train.pt", key,
                               lambda: collect_predictions(wm, train_split, pc, seed=pc.get("seed", 0),
                                                           progress=progress))
    val_preds = cached_predictions(run_dir / "predictions_test.pt", key,
                                   lambda: collect_predictions(wm, val_split, {**pc, "n_rollouts": pc["n_val_rollouts"]},
                                                               seed=pc.get("seed", 0), progress=progress))
    del wm
    frames, val_frames = all_frames(train_split), all_frames(val_split)[::7]

    ae.requires_grad_(False).decoder.requires_grad_(True)
    ae.train()
    ema = copy.deepcopy(ae).requires_grad_(False).eval()
    opt = torch.optim.AdamW(ae.decoder.parameters(), lr=tc["lr"], weight_decay=tc.get("weight_decay", 0.0))
    step = resume(latest, log, ae, ema, opt)
    total, stop_at = tc["total_steps"], stop_step(step, tc, max_steps)
    weights = {"reconstruction": 1.0, "prediction": tc["prediction_weight"], "cycle": tc["cycle_weight"]}
    rng = np.random.default_rng(tc.get("seed", 0) + step)
    from tqdm.auto import tqdm
    bar = tqdm(total=stop_at, initial=step, desc="fine-tune decoder", disable=not progress)
    t_last, history = time.time(), []

    def save():
        config_out = {"autoencoder": ae_config, "train_config": config}
        save_checkpoint(latest, model=ae.state_dict(), ema=ema.state_dict(), opt=opt.state_dict(),
                        config=config_out, train_steps=step)

    while step < stop_at:
        for group in opt.param_groups:
            group["lr"] = lr_at(step, base_lr=tc["lr"], total_steps=total, schedule=tc.get("lr_schedule", "cosine"),
                                warmup=tc.get("warmup", 50))
        real = images_to_tensor(frames[rng.integers(0, len(frames), tc["batch_size"])]).to(device)
        predicted, truth = preds.batch(rng.integers(0, len(preds), tc["batch_size"]))
        terms = decoder_losses(ae, real, predicted.to(device), truth.to(device), bf16=bool(tc.get("bf16", False)))
        loss = sum(weights[name] * value for name, value in terms.items())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        # the decoder only: averaging the frozen encoder with itself would still move it by rounding
        update_ema(ema.decoder, ae.decoder, ema_decay_at(step, tc.get("ema_decay", 0.99), tc.get("ema_warmup", False)))
        step += 1
        history.append({"loss": loss.item(), **{f"{name}_loss": value.item() for name, value in terms.items()}})
        bar.update(1)
        if step % tc.get("log_every", 50) == 0:
            now = time.time()
            record = {"step": step, **{key: float(np.mean([h[key] for h in history])) for key in history[0]},
                      "sec_per_step": (now - t_last) / len(history)}
            if step % tc.get("val_every", 250) == 0:
                record["val_psnr"] = reconstruction_psnr(ema, val_frames, device)
                record["val_prediction_psnr"] = prediction_psnr(ema, val_preds, device)
            log.write(**record)
            bar.set_postfix(loss=f"{record['loss']:.4f}")
            t_last, history = now, []
        if step % tc.get("ckpt_every", 250) == 0:
            save()
    save()
    bar.close()
    return latest


def main(argv=None):
    command_line(train, "Fine-tune the autoencoder's decoder on the world model's rollouts.", argv)


if __name__ == "__main__":
    main()
