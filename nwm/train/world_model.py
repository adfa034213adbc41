"""Train a CDiT world model with the official objective (reference nwm-official §2, §4.5-4.6, §5).

Per step: ``batch_size`` context windows, each with ``goals_per_obs`` targets at random time shifts;
the context latents are repeated per goal (x_cond (B*G, ctx, C, h, w)); loss = MSE + VLB. AdamW, gradient
clipping, EMA, optional bf16 autocast, resume from ``latest.pt``, a JSONL log, periodic sample PNGs,
and validation losses with the true and with shuffled actions (the gap says whether the model uses
the action at all). Launch with ``nwm train world-model CONFIG`` or ``torchrun ... -m nwm.train.world_model``.

Departure (named, measured): frames are encoded once by the autoencoder and training reads latents,
which equals the official per-step encoding for a deterministic autoencoder.
"""
from __future__ import annotations

import copy
import time
from pathlib import Path

import numpy as np
import torch

from nwm.checkpoints import load_autoencoder, load_checkpoint, load_into, model_state_dict, save_checkpoint, sha256
from nwm.data import actions as A
from nwm.data.datasets import TrainingDataset, TrajectorySplit
from nwm.data.transforms import images_to_tensor, tensor_to_images
from nwm.diffusion import Sampler, create_diffusion, model_sampler
from nwm.models.cdit import CDiT_models
from nwm.train.common import (JsonlLog, command_line, ema_decay_at, init_distributed, keyed_cache, lr_at,
                              pick_device, resume, set_threads, stop_step, update_ema)


def open_split(data: dict, split: str, preload: bool = True) -> TrajectorySplit:
    return TrajectorySplit.open(data["root"], data[f"{split}_split"], dataset_name=data.get("dataset_name"),
                                data_config=data.get("data_config"), image_size=data["image_size"],
                                preload=preload, progress=True)


@torch.no_grad()
def encode_split(split: TrajectorySplit, autoencoder, device, batch: int = 256, cache: Path | None = None,
                 key: str = "") -> dict[str, torch.Tensor]:
    """Latents (T, C, h, w) per trajectory, in float16 to halve the memory; cached on disk by ``key``."""
    def encode():
        from tqdm.auto import tqdm
        latents = {}
        for name in tqdm(split.names, desc="encoding frames", unit="traj"):
            frames = split.frames.frames(name, range(split.length(name)))
            out = [autoencoder.encode(images_to_tensor(frames[i:i + batch]).to(device)).half().cpu()
                   for i in range(0, len(frames), batch)]
            latents[name] = torch.cat(out)
        return latents
    return keyed_cache(cache, key, encode)


class LatentBatches:
    """Training batches in latent space with the official windows, offsets and actions."""

    def __init__(self, dataset: TrainingDataset, latents: dict[str, torch.Tensor], generator: torch.Generator):
        self.dataset, self.latents, self.generator = dataset, latents, generator
        self.split = dataset.split

    def example(self, index: int, imagined: int = 0):
        """Context latents (ctx + m, C, h, w), goal latents (G, ...), actions (G, 3), offsets (G,) and the
        metric steps (m, 3) into the context's last ``imagined`` = m frames: with m > 0 the window starts
        m frames earlier (the trajectory's first frame repeated, standing still, where it has no history)."""
        name, curr, offsets = self.dataset.draw(index, self.generator)
        poses, z = self.split.poses[name], self.latents[name]
        ctx = self.dataset.context_size
        target_poses = poses[curr + offsets]
        act = A.poses_to_action(poses[curr], target_poses, self.split.spacing)  # (G, 3)
        frames = np.clip(np.arange(curr - ctx - imagined + 1, curr + 1), 0, None)
        steps = A.relative_pose(poses[frames[ctx - 1:-1]], poses[frames[ctx:]])  # (m, 3)
        return z[torch.from_numpy(frames)], z[curr + offsets], act, offsets, steps

    def sample(self, batch_size: int, imagined: int = 0, imagine=None):
        """x_cond (B*G, ctx, C, h, w), x (B*G, C, h, w), y (B*G, 3), rel_t (B*G,).

        With ``imagined`` m > 0 the context's last m frames are the model's own: ``imagine(window, steps)``
        rolls the m frames out from the ctx true frames before them, following the true steps (B, m, 3)."""
        idx = torch.randint(len(self.dataset), (batch_size,), generator=self.generator).tolist()
        ctx, tgt, act, off, steps = zip(*(self.example(i, imagined) for i in idx))
        g = len(off[0])
        x_cond = torch.stack(ctx).float()
        if imagined:
            window = x_cond[:, :-imagined]
            own = imagine(window, torch.from_numpy(np.stack(steps)).float())  # (B, m, C, h, w)
            x_cond = torch.cat([window, own.to(window)], 1)[:, imagined:]
        x_cond = x_cond.repeat_interleave(g, 0)
        x = torch.cat(tgt).float()
        y = torch.from_numpy(np.concatenate(act)).float()
        rel_t = A.relative_time(torch.from_numpy(np.concatenate(off)).float())
        return x_cond, x, y, rel_t


def imagined_frames(probability: float, max_frames: int, generator: torch.Generator) -> int:
    """How many of this step's context frames the model imagines itself: 0 with 1 - ``probability``,
    else uniform in 1..``max_frames``.

    Departure (``train.own_context``, official 0): a rollout conditions on its own predictions, whose
    errors a model trained on true context alone has never seen and so compounds; training on windows
    that end in its own (EMA, default-sampler) rollout shows it those errors (scheduled sampling).
    Inference is unchanged. Measured on the embedded world (README): it lowered rollout PSNR."""
    if probability <= 0 or torch.rand((), generator=generator).item() >= probability:
        return 0
    return int(torch.randint(1, max_frames + 1, (), generator=generator))


def noisy_context(x_cond: torch.Tensor, max_std: float, generator: torch.Generator):
    """Context latents (N, ctx, C, h, w) plus Gaussian noise of a std drawn per frame from U(0, max_std);
    returns the noised latents and the stds (N, ctx), or (x_cond, None) when ``max_std`` is 0.

    Departure (``train.context_noise``, official 0): a rollout conditions on its own imperfect predictions,
    which a model trained on clean context alone has never seen; noising the context during training
    (as GameNGen does) teaches it to lean on what a noisy frame still shows. A model built with
    ``model.context_noise_embedding`` is also told each frame's std, and a rollout may then noise the
    frames it feeds back by a chosen std (``WorldModel.rollout(context_noise=...)``)."""
    if max_std <= 0:
        return x_cond, None
    std = torch.rand(x_cond.shape[:2], generator=generator) * max_std  # (N, ctx)
    noise = torch.randn(x_cond.shape, generator=generator)
    return x_cond + (std[..., None, None, None] * noise).to(x_cond.device), std.to(x_cond.device)


def build_cdit(config: dict) -> torch.nn.Module:
    model = config["model"]
    return CDiT_models[model["name"]](context_size=config["data"]["context_size"],
                                      input_size=model["latent_size"], in_channels=model.get("latent_channels", 4),
                                      context_noise_embedding=model.get("context_noise_embedding", False))


def checkpoint_config(config: dict, ae_config: dict, ae_path: str) -> dict:
    """The plain-dict config stored in our checkpoints: enough to rebuild the model for inference."""
    return {"model": config["model"]["name"], "latent_size": config["model"]["latent_size"],
            "latent_channels": config["model"].get("latent_channels", 4),
            "context_noise_embedding": config["model"].get("context_noise_embedding", False),
            "rollout_context_noise": config["model"].get("rollout_context_noise", 0.0),
            "context_size": config["data"]["context_size"], "image_size": config["data"]["image_size"],
            "metric_waypoint_spacing": None, "diffusion": config.get("diffusion", {}),
            "use_actions": config["train"].get("use_actions", True),
            "autoencoder": {**ae_config, "path": ae_path}, "train_config": config}


@torch.no_grad()
def validation_losses(model, diffusion, batch, seed: int = 0) -> dict:
    """Loss on a fixed batch with the true actions and with actions shuffled across examples."""
    x_cond, x, y, rel_t = batch
    g = torch.Generator().manual_seed(seed)
    t = torch.randint(0, diffusion.num_timesteps, (x.shape[0],), generator=g)
    noise = torch.randn(x.shape, generator=g)
    perm = torch.roll(torch.arange(x.shape[0]), 1)  # every example gets another's action
    out = {}
    for label, actions in (("val_loss", y), ("val_loss_shuffled", y[perm])):
        terms = diffusion.training_losses(model, x, t, dict(y=actions, x_cond=x_cond, rel_t=rel_t), noise=noise)
        out[label] = terms["mse"].mean().item()
    return out


def save_samples(path: Path, ema, autoencoder, sampler: Sampler, batch, n: int = 8, seed: int = 0) -> None:
    """A PNG of rows (last context frame | ground truth | prediction) from the EMA model, sampled as the
    explorer samples (the default sampler)."""
    import cv2
    x_cond, x, y, rel_t = (b[:n] for b in batch)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        z = sampler.sample(lambda xt, t: ema(xt, t, y=y, x_cond=x_cond, rel_t=rel_t),
                           torch.randn(x.shape, generator=g), noise=lambda: torch.randn(x.shape, generator=g))
        rows = [autoencoder.decode(x_cond[:, -1]), autoencoder.decode(x), autoencoder.decode(z)]
    grid = np.concatenate([np.concatenate(list(tensor_to_images(r)), 1) for r in rows], 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(cv2.resize(grid, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST),
                                        cv2.COLOR_RGB2BGR))


def train(config: dict, max_steps: int | None = None, progress: bool = True) -> Path:
    tc, data = config["train"], config["data"]
    set_threads(tc.get("threads", 1))
    device = pick_device(tc.get("device"))
    info = init_distributed(device)
    if device.type == "cuda":
        device = torch.device("cuda", info.local_rank)
        torch.cuda.set_device(device)
    run_dir = Path(config.get("results_dir", "runs")) / config["run_name"]
    ckpt_dir = run_dir / "checkpoints"
    log = JsonlLog(run_dir / "log.jsonl", enabled=info.is_main)

    autoencoder, ae_config = load_autoencoder(config["autoencoder"], device)
    train_split, val_split = open_split(data, "train"), open_split(data, "test")
    ae_key = sha256(config["autoencoder"])
    latents_dir = Path(config.get("latents_dir") or run_dir)  # runs with one autoencoder may share a cache
    train_latents = encode_split(train_split, autoencoder, device, cache=latents_dir / "latents_train.pt",
                                 key=f"{ae_key}:{len(train_split.names)}")
    val_latents = encode_split(val_split, autoencoder, device, cache=latents_dir / "latents_test.pt",
                               key=f"{ae_key}:{len(val_split.names)}")
    make_ds = lambda split: TrainingDataset(split, context_size=data["context_size"],
                                            len_traj_pred=data["len_traj_pred"], min_offset=data["min_offset"],
                                            max_offset=data["max_offset"], goals_per_obs=data["goals_per_obs"])
    gen = torch.Generator().manual_seed(tc.get("seed", 0) * max(1, info.world_size) + info.rank)
    batches = LatentBatches(make_ds(train_split), train_latents, gen)
    val_batch = LatentBatches(make_ds(val_split), val_latents, torch.Generator().manual_seed(1234)).sample(32)

    model = build_cdit(config).to(device)
    ema = copy.deepcopy(model).requires_grad_(False).eval()
    opt = torch.optim.AdamW(model.parameters(), lr=tc["lr"], weight_decay=tc.get("weight_decay", 0.0))
    diffusion_kwargs = config.get("diffusion", {})
    diffusion = create_diffusion("", **diffusion_kwargs)
    sampler = model_sampler(diffusion_kwargs)  # the sample PNGs are drawn as the explorer draws
    latest = ckpt_dir / "latest.pt"
    step = resume(latest, log, model, ema, opt, gen, verbose=info.is_main)
    if step == 0 and config.get("from_checkpoint"):
        state = model_state_dict(load_checkpoint(config["from_checkpoint"]), use_ema=True)
        if model.context_noise_embedder is not None:  # from a model without one: it starts at its zero init
            fresh = {k: v for k, v in model.state_dict().items() if k.startswith("context_noise_embedder.")}
            state = {**fresh, **state}
        load_into(model, state, "CDiT")
        ema.load_state_dict(model.state_dict())
    ddp_model = model
    if info.world_size > 1:
        ddp_model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)

    total = tc["total_steps"]
    stop_at = stop_step(step, tc, max_steps)
    ckpt_config = checkpoint_config(config, ae_config, str(Path(config["autoencoder"]).resolve()))
    ckpt_config["metric_waypoint_spacing"] = train_split.spacing
    use_actions = tc.get("use_actions", True)
    bf16 = bool(tc.get("bf16", False))

    def model_fn(x, t, **kwargs):  # bf16 inside the network only; the losses stay in fp32
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            return ddp_model(x, t, **kwargs).float()

    imagine = None
    if tc.get("own_context", 0.0) > 0:
        from nwm.world_model import WorldModel
        imagination = WorldModel(ema, autoencoder, metric_waypoint_spacing=train_split.spacing,
                                 diffusion_kwargs=diffusion_kwargs, device=device,
                                 precision="bf16" if bf16 else "fp32", use_actions=use_actions)
        imagine = lambda window, steps: imagination.rollout(  # each rank imagines with its own noise
            window, steps, seed=step * max(1, info.world_size) + info.rank).latents

    from tqdm.auto import tqdm
    bar = tqdm(total=stop_at, initial=step, desc="train world model", disable=not (progress and info.is_main))
    t_last, losses = time.time(), []
    while step < stop_at:
        lr = lr_at(step, base_lr=tc["lr"], total_steps=total, schedule=tc.get("lr_schedule", "constant"),
                   warmup=tc.get("warmup", 0))
        for group in opt.param_groups:
            group["lr"] = lr
        imagined = imagined_frames(tc.get("own_context", 0.0), tc.get("own_context_frames", 4), gen)
        x_cond, x, y, rel_t = (b.to(device) for b in batches.sample(tc["batch_size"], imagined, imagine))
        x_cond, context_std = noisy_context(x_cond, tc.get("context_noise", 0.0), gen)
        t = torch.randint(0, diffusion.num_timesteps, (x.shape[0],), device=device)
        kwargs = dict(y=y if use_actions else None, x_cond=x_cond, rel_t=rel_t)
        if model.context_noise_embedder is not None:
            kwargs["context_noise"] = context_std
        opt.zero_grad(set_to_none=True)
        loss = diffusion.training_losses(model_fn, x, t, kwargs)["loss"].mean()
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), tc.get("grad_clip", 10.0))
        opt.step()
        update_ema(ema, model, ema_decay_at(step, tc.get("ema_decay", 0.9999), tc.get("ema_warmup", False)))
        step += 1
        losses.append(loss.item())
        bar.update(1)
        if info.is_main and step % tc.get("log_every", 50) == 0:
            now = time.time()
            record = dict(step=step, loss=float(np.mean(losses)), lr=lr, grad_norm=float(grad_norm),
                          sec_per_step=(now - t_last) / len(losses))
            if step % tc.get("val_every", 500) == 0:
                record.update(validation_losses(ema, diffusion, [b.to(device) for b in val_batch]))
            log.write(**record)
            bar.set_postfix(loss=f"{record['loss']:.4f}")
            t_last, losses = now, []
        if info.is_main and (step % tc.get("ckpt_every", 500) == 0 or step == stop_at):
            save_checkpoint(latest, model=model.state_dict(), ema=ema.state_dict(), opt=opt.state_dict(),
                            config=ckpt_config, train_steps=step, rng=gen.get_state())
            if step % tc.get("keep_every", 5000) == 0:
                save_checkpoint(ckpt_dir / f"{step:07d}.pt", model=model.state_dict(), ema=ema.state_dict(),
                                config=ckpt_config, train_steps=step)
        if info.is_main and step % tc.get("sample_every", 2000) == 0:
            save_samples(run_dir / "samples" / f"{step:07d}.png", ema, autoencoder, sampler,
                         [b.to(device) for b in val_batch])
    bar.close()
    if info.world_size > 1:
        torch.distributed.destroy_process_group()
    return latest


def main(argv=None):
    command_line(train, "Train a CDiT world model (torchrun-ready).", argv)


if __name__ == "__main__":
    main()
