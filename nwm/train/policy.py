"""Train a NoMaD policy (reference nomad-official §5): ``nwm train policy configs/embedded_nomad.yaml``.

Per step: a batch of NoMaD samples (context C+1 frames, a goal 0..20 frames ahead or a random negative,
the next T normalised per-step deltas); the goal is masked for a Bernoulli(goal_mask_prob) share; loss =
alpha x distance MSE + (1 - alpha) x action-masked eps MSE. AdamW, the official EMA (diffusers
``EMAModel`` power 0.75: decay 1 - (1 + step)^-0.75, capped), resume from ``latest.pt``, a JSONL log and a
validation loss on a fixed batch of the test split. Checkpoints hold ``model``, ``ema``, ``opt``,
``train_steps``, ``rng`` and a ``config`` that :func:`nwm.planning.policy.load_nomad` rebuilds the model from.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from nwm.checkpoints import save_checkpoint
from nwm.data.actions import to_local
from nwm.data.transforms import images_to_tensor
from nwm.models.nomad import NoMaD
from nwm.planning.policy import load_nomad_state_dict, waypoints_to_deltas
from nwm.train.common import (JsonlLog, command_line, lr_at, pick_device, resume, set_threads, stop_step,
                              update_ema)
from nwm.train.world_model import open_split

MAX_DIST = 20          # distance label of negatives (official max_dist_cat)
ACTION_MIN_DIST = 3    # action_mask: MIN < distance < MAX_DIST (official action min/max_dist_cat)


class NoMaDDataset(torch.utils.data.Dataset):
    """NoMaD training samples over a :class:`~nwm.data.datasets.TrajectorySplit` (reference §5).

    For each trajectory, curr runs from C to len - end_slack - T (exclusive). A goal offset is drawn
    uniformly in [0, min(20, len - curr - 1)]; 0 gives a negative (a random frame of a random
    trajectory, distance label 20, no action loss). ``action_mask`` = 3 < distance < 20 and not negative.
    Item: context (C+1, 3, S, S) and goal (3, S, S) in [-1, 1], actions (T, 2) normalised deltas,
    distance (), action_mask (). Offsets depend only on (seed, epoch, index).
    """

    def __init__(self, split, context_size: int = 3, len_traj_pred: int = 8, end_slack: int = 0, seed: int = 0):
        self.split, self.context_size, self.len_traj_pred, self.seed, self.epoch = \
            split, context_size, len_traj_pred, seed, 0
        self.index = [(name, curr) for name in split.names
                      for curr in range(context_size, split.length(name) - end_slack - len_traj_pred)]
        if not self.index:
            raise ValueError(f"no trajectory has more than {context_size + len_traj_pred + end_slack} frames")

    def __len__(self):
        return len(self.index)

    def set_epoch(self, epoch: int):
        self.epoch = int(epoch)

    def _images(self, name, times):
        return images_to_tensor(self.split.frames.frames(name, times))

    def __getitem__(self, i):
        g = torch.Generator().manual_seed((self.seed * 1_000_003 + self.epoch) * 10_000_019 + i)
        name, curr = self.index[i]
        poses = self.split.poses[name]
        max_goal = min(MAX_DIST, len(poses) - curr - 1)
        offset = int(torch.randint(0, max_goal + 1, (1,), generator=g))
        if offset == 0:  # negative: a frame from anywhere
            other = self.split.names[int(torch.randint(len(self.split.names), (1,), generator=g))]
            goal_name, goal_t, distance = other, int(torch.randint(self.split.length(other), (1,), generator=g)), MAX_DIST
        else:
            goal_name, goal_t, distance = name, curr + offset, offset
        future = poses[curr + 1:curr + 1 + self.len_traj_pred]
        waypoints = torch.from_numpy(to_local(future[:, :2], poses[curr, :2], poses[curr, 2]) / self.split.spacing)
        return {
            "context": self._images(name, range(curr - self.context_size, curr + 1)),
            "goal": self._images(goal_name, [goal_t])[0],
            "actions": waypoints_to_deltas(waypoints.float()),
            "distance": torch.tensor(float(distance)),
            "action_mask": torch.tensor(float(ACTION_MIN_DIST < distance < MAX_DIST and offset > 0)),
        }


def nomad_loss(model: NoMaD, batch: dict, goal_mask_prob: float = 0.5, alpha: float = 1e-4, generator=None):
    """NoMaD's objective: alpha * distance MSE + (1 - alpha) * action-masked eps MSE, with the goal masked
    for a Bernoulli(goal_mask_prob) share of samples. The distance term is masked per sample to the
    goal-conditioned ones (what the official code intends; its scalar mask is a no-op, reference §1.7)."""
    ctx, goal, actions = batch["context"], batch["goal"], batch["actions"]
    b = ctx.shape[0]
    goal_mask = (torch.rand(b, generator=generator) < goal_mask_prob).long()
    cond = model.encode(ctx, goal, goal_mask)
    dist = model.dist_pred_net(cond)[:, 0]
    visible = (1 - goal_mask).float()
    dist_loss = ((dist - batch["distance"]) ** 2 * visible).sum() / visible.sum().clamp(min=1)
    noise = torch.randn(actions.shape, generator=generator)
    t = torch.randint(0, model.schedule.num_train_timesteps, (b,), generator=generator)
    eps = model.noise_pred_net(model.schedule.add_noise(actions, noise, t), t, cond)
    per_sample = ((eps - noise) ** 2).mean(dim=(1, 2))
    mask = batch["action_mask"]
    diffusion_loss = (per_sample * mask).mean() / (mask.mean() + 1e-2)
    return alpha * dist_loss + (1 - alpha) * diffusion_loss, {"dist": dist_loss.item(), "diffusion": diffusion_loss.item()}


def nomad_ema_decay(step: int, max_decay: float = 0.9999, power: float = 0.75) -> float:
    """diffusers 0.11 ``EMAModel(power=0.75)``, as NoMaD trains: 1 - (1 + step)^-power, capped."""
    return min(1 - (1 + step) ** -power, max_decay)


def _batch(data: NoMaDDataset, batch_size: int, generator: torch.Generator) -> dict:
    idx = torch.randint(len(data), (batch_size,), generator=generator).tolist()
    return torch.utils.data.default_collate([data[i] for i in idx])


def build_nomad(config: dict) -> NoMaD:
    model = dict(config["model"])
    preset = model.pop("preset", "tiny")
    return NoMaD(preset, **{k: tuple(v) if isinstance(v, list) else v for k, v in model.items()})


def train(config: dict, max_steps: int | None = None, progress: bool = True) -> Path:
    """Train (or resume) the policy a config describes; returns ``<results_dir>/<run_name>/checkpoints/latest.pt``."""
    tc, data = config["train"], config["data"]
    set_threads(tc.get("threads", 1))
    device = pick_device(tc.get("device"))
    run_dir = Path(config.get("results_dir", "runs")) / config["run_name"]
    latest = run_dir / "checkpoints" / "latest.pt"
    log = JsonlLog(run_dir / "log.jsonl")
    torch.manual_seed(tc.get("seed", 0))
    model, ema = build_nomad(config).to(device), build_nomad(config).to(device).requires_grad_(False).eval()
    ema.load_state_dict(model.state_dict())
    if data["image_size"] != model.config["image_size"]:
        raise ValueError(f"data.image_size {data['image_size']} differs from the model's "
                         f"{model.config['image_size']}: set one to the other")
    opt = torch.optim.AdamW(model.parameters(), lr=tc["lr"], weight_decay=tc.get("weight_decay", 0.01))
    gen = torch.Generator().manual_seed(tc.get("seed", 0))
    step = resume(latest, log, model, ema, opt, gen, load_state=load_nomad_state_dict)

    train_split, val_split = open_split(data, "train"), open_split(data, "test")
    make = lambda split: NoMaDDataset(split, model.context_size, model.len_traj_pred, seed=tc.get("seed", 0))
    train_data = make(train_split)
    val_batch = _batch(make(val_split), min(32, tc["batch_size"]), torch.Generator().manual_seed(1234))
    ckpt_config = {**{k: list(v) if isinstance(v, tuple) else v for k, v in model.config.items()},
                   "metric_waypoint_spacing": train_split.spacing, "train_config": config}
    goal_mask_prob, alpha = tc.get("goal_mask_prob", 0.5), tc.get("alpha", 1e-4)
    total = tc["total_steps"]
    stop_at = stop_step(step, tc, max_steps)

    def save():
        save_checkpoint(latest, model=model.state_dict(), ema=ema.state_dict(), opt=opt.state_dict(),
                        config=ckpt_config, train_steps=step, rng=gen.get_state())

    from tqdm.auto import tqdm
    bar = tqdm(total=stop_at, initial=step, desc="train policy", disable=not progress)
    t_last, losses, parts = time.time(), [], []
    model.train()
    while step < stop_at:
        lr = lr_at(step, base_lr=tc["lr"], total_steps=total, schedule=tc.get("lr_schedule", "constant"),
                   warmup=tc.get("warmup", 0))
        for group in opt.param_groups:
            group["lr"] = lr
        train_data.set_epoch(step // max(1, len(train_data) // tc["batch_size"]))
        batch = {k: v.to(device) for k, v in _batch(train_data, tc["batch_size"], gen).items()}
        loss, terms = nomad_loss(model, batch, goal_mask_prob, alpha, generator=gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), tc.get("grad_clip", 10.0))
        opt.step()
        step += 1
        update_ema(ema, model, nomad_ema_decay(step, tc.get("ema_max_decay", 0.9999), tc.get("ema_power", 0.75)))
        losses.append(loss.item())
        parts.append(terms)
        bar.update(1)
        if step % tc.get("log_every", 50) == 0 or step == stop_at:
            now = time.time()
            record = dict(step=step, loss=float(np.mean(losses)), lr=lr, grad_norm=float(grad_norm),
                          dist_loss=float(np.mean([p["dist"] for p in parts])),
                          diffusion_loss=float(np.mean([p["diffusion"] for p in parts])),
                          sec_per_step=(now - t_last) / len(losses))
            if step % tc.get("val_every", 500) == 0 or step == stop_at:
                with torch.no_grad():  # fixed noise and goal masks: comparable across steps
                    val, _ = nomad_loss(ema, {k: v.to(device) for k, v in val_batch.items()}, goal_mask_prob,
                                        alpha, generator=torch.Generator().manual_seed(0))
                record["val_loss"] = val.item()
            log.write(**record)
            bar.set_postfix(loss=f"{record['loss']:.4f}")
            t_last, losses, parts = now, [], []
        if step % tc.get("ckpt_every", 250) == 0 or step == stop_at:
            save()
    bar.close()
    return latest


def main(argv=None):
    command_line(train, "Train a NoMaD policy on a trajectory-folder dataset.", argv)


if __name__ == "__main__":
    main()
