"""Train a NoMaD policy (docs/reference.md, NoMaD training): ``nwm train policy configs/embedded_nomad.yaml``.

Per step: a batch of NoMaD samples (context C+1 frames, a goal 0..20 frames ahead or a random negative,
the next T normalised per-step deltas); the goal is masked for a Bernoulli(goal_mask_prob) share; loss =
alpha x distance MSE + (1 - alpha) x action-masked eps MSE. AdamW, the official EMA (diffusers
``EMAModel`` power 0.75: decay 1 - (1 + step)^-0.75, capped), resume from ``latest.pt``, a JSONL log and a
loss on a fixed batch of the test split (``test_loss``). Checkpoints hold ``model``, ``ema``, ``opt``,
``train_steps``, ``rng`` and a ``config`` that :func:`nwm.planning.policy.load_nomad` rebuilds the model from.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from nwm.data.actions import to_local
from nwm.data.transforms import images_to_tensor
from nwm.models.nomad import NoMaD
from nwm.planning.policy import load_nomad_state_dict, waypoints_to_deltas
from nwm.train.common import Run, Trainer, command_line, open_split, start_run, train_loop
from nwm.train.config import ConfigError, RunConfig, TrainConfig, parse_config

MAX_DIST = 20          # distance label of negatives (official max_dist_cat)
ACTION_MIN_DIST = 3    # action_mask: MIN < distance < MAX_DIST (official action min/max_dist_cat)


class NoMaDDataset(torch.utils.data.Dataset):
    """NoMaD training samples over a :class:`~nwm.data.datasets.TrajectorySplit` (docs/reference.md, NoMaD training).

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
    goal-conditioned ones (what the official code intends; its scalar mask is a no-op, docs/reference.md, NoMaD training)."""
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


def _batch(data: NoMaDDataset, batch_size: int, generator: torch.Generator) -> dict:
    idx = torch.randint(len(data), (batch_size,), generator=generator).tolist()
    return torch.utils.data.default_collate([data[i] for i in idx])


@dataclass(frozen=True, kw_only=True)
class PolicyTrainConfig(TrainConfig):
    weight_decay: float = 0.01       # the AdamW default, as the official NoMaD code leaves it
    ema_power: float | None = 0.75   # diffusers EMAModel(power=0.75), as NoMaD trains
    goal_mask_prob: float = 0.5
    alpha: float = 1e-4              # weight of the distance loss

    def __post_init__(self):
        super().__post_init__()
        if self.bf16 is not False:
            raise ConfigError(f"train.bf16 is {self.bf16!r}, but the policy trains in fp32 only: leave it out")


@dataclass(frozen=True, kw_only=True)
class PolicyConfig(RunConfig):
    model: dict = field(default_factory=dict)  # preset (default "tiny") and any of its settings to override
    train: PolicyTrainConfig


def build_nomad(model: dict) -> NoMaD:
    model = dict(model)
    preset = model.pop("preset", "tiny")
    return NoMaD(preset, **{k: tuple(v) if isinstance(v, list) else v for k, v in model.items()})


class PolicyTrainer(Trainer):
    """NoMaD's objective on random samples of the training split; a fixed test-split batch scores the EMA."""
    desc = "train policy"

    def __init__(self, config: PolicyConfig, raw: dict, run: Run):
        self.config, self.run, tc = config, run, config.train
        torch.manual_seed(tc.seed)
        self.model = build_nomad(config.model).to(run.device)
        self.ema = build_nomad(config.model).to(run.device).requires_grad_(False).eval()
        self.ema.load_state_dict(self.model.state_dict())
        if config.data.image_size != self.model.config["image_size"]:
            raise ValueError(f"data.image_size {config.data.image_size} differs from the model's "
                             f"{self.model.config['image_size']}: set one to the other")
        self.generator = torch.Generator().manual_seed(tc.seed)
        train_split, test_split = open_split(config.data, "train"), open_split(config.data, "test")
        make = lambda split: NoMaDDataset(split, self.model.context_size, self.model.len_traj_pred, seed=tc.seed)
        self.train_data = make(train_split)
        self.test_batch = {k: v.to(run.device) for k, v in
                           _batch(make(test_split), min(32, tc.batch_size), torch.Generator().manual_seed(1234)).items()}
        self.ckpt_config = {**{k: list(v) if isinstance(v, tuple) else v for k, v in self.model.config.items()},
                            "metric_waypoint_spacing": train_split.spacing, "train_config": raw}
        self.model.train()

    def load_state(self, module, state) -> None:
        load_nomad_state_dict(module, state)

    def loss(self, step: int):
        tc = self.config.train
        self.train_data.set_epoch(step // max(1, len(self.train_data) // tc.batch_size))
        batch = {k: v.to(self.run.device) for k, v in _batch(self.train_data, tc.batch_size, self.generator).items()}
        loss, terms = nomad_loss(self.model, batch, tc.goal_mask_prob, tc.alpha, generator=self.generator)
        return loss, {"dist_loss": terms["dist"], "diffusion_loss": terms["diffusion"]}

    @torch.no_grad()
    def evaluate(self) -> dict[str, float]:
        tc = self.config.train
        test, _ = nomad_loss(self.ema, self.test_batch, tc.goal_mask_prob, tc.alpha,  # fixed noise and goal
                             generator=torch.Generator().manual_seed(0))          # masks: comparable across steps
        return {"test_loss": test.item()}

    def checkpoint_config(self) -> dict:
        return self.ckpt_config


def train(config: dict, max_steps: int | None = None, progress: bool = True) -> Path:
    """Train (or resume) the policy a config describes; returns ``<results_dir>/<run_name>/checkpoints/latest.pt``."""
    typed = parse_config(config, PolicyConfig)
    run = start_run(typed)
    return train_loop(PolicyTrainer(typed, config, run), run, typed.train, max_steps, progress)


def main(argv=None):
    command_line(train, "Train a NoMaD policy on a trajectory-folder dataset.", argv)


if __name__ == "__main__":
    main()
