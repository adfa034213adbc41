"""Train the tiny autoencoder on a trajectory-folder dataset's frames.

Loss: MSE + L1 on image gradients (sharp wall edges). After training the latent scale is measured so
that scaled latents have unit variance (the role SD-VAE's 0.18215 plays), and stored in the weights.
"""
from __future__ import annotations

import copy
import time
from pathlib import Path

import numpy as np
import torch

from nwm.checkpoints import save_checkpoint
from nwm.data.transforms import images_to_tensor
from nwm.metrics.image import psnr
from nwm.models.autoencoder import TinyAutoencoder, reconstruction_loss
from nwm.train.common import (JsonlLog, command_line, ema_decay_at, lr_at, pick_device, resume, set_threads,
                              stop_step, update_ema)
from nwm.train.world_model import open_split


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


def train(config: dict, max_steps: int | None = None, progress: bool = True) -> Path:
    tc, data, mc = config["train"], config["data"], config["model"]
    set_threads(tc.get("threads", 1))
    device = pick_device(tc.get("device"))
    run_dir = Path(config.get("results_dir", "runs")) / config["run_name"]
    latest = run_dir / "checkpoints" / "latest.pt"
    log = JsonlLog(run_dir / "log.jsonl")
    frames = all_frames(open_split(data, "train"))
    val_frames = all_frames(open_split(data, "test"))[::7]
    ae = TinyAutoencoder(data["image_size"], tuple(mc.get("channels", (32, 64, 128))),
                         mc.get("latent_channels", 4)).to(device)
    ema = copy.deepcopy(ae).requires_grad_(False)
    opt = torch.optim.AdamW(ae.parameters(), lr=tc["lr"], weight_decay=tc.get("weight_decay", 0.0))
    step = resume(latest, log, ae, ema, opt)
    total = tc["total_steps"]
    stop_at = stop_step(step, tc, max_steps)
    rng = np.random.default_rng(tc.get("seed", 0) + step)
    bf16 = bool(tc.get("bf16", False))
    from tqdm.auto import tqdm
    bar = tqdm(total=stop_at, initial=step, desc="train autoencoder", disable=not progress)
    t_last, losses = time.time(), []

    def save():
        ema.scale.fill_(measure_scale(ema, frames, device))
        save_checkpoint(latest, model=ae.state_dict(), ema=ema.state_dict(), opt=opt.state_dict(),
                        config={"autoencoder": ema.config()}, train_steps=step)

    while step < stop_at:
        for group in opt.param_groups:
            group["lr"] = lr_at(step, base_lr=tc["lr"], total_steps=total, schedule=tc.get("lr_schedule", "cosine"),
                                warmup=tc.get("warmup", 100))
        x = images_to_tensor(frames[rng.integers(0, len(frames), tc["batch_size"])]).to(device)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            recon = ae.decode_unscaled(ae.encode_unscaled(x))
        loss = reconstruction_loss(recon.float(), x)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        update_ema(ema, ae, ema_decay_at(step, tc.get("ema_decay", 0.999), tc.get("ema_warmup", True)))
        step += 1
        losses.append(loss.item())
        bar.update(1)
        if step % tc.get("log_every", 50) == 0:
            now = time.time()
            record = dict(step=step, loss=float(np.mean(losses)), sec_per_step=(now - t_last) / len(losses))
            if step % tc.get("val_every", 500) == 0:
                record["val_psnr"] = reconstruction_psnr(ema, val_frames, device)
            log.write(**record)
            bar.set_postfix(loss=f"{record['loss']:.4f}")
            t_last, losses = now, []
        if step % tc.get("ckpt_every", 250) == 0:
            save()
    save()
    bar.close()
    return latest


def main(argv=None):
    command_line(train, "Train the tiny autoencoder.", argv)


if __name__ == "__main__":
    main()
