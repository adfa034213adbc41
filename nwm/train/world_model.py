"""Train a CDiT world model with the official objective (docs/design.md: Diffusion, Training windows, Training recipe and checkpoint format).

Per step: ``batch_size`` context windows, each with ``goals_per_obs`` targets at random time shifts;
the context latents are repeated per goal (x_cond (B*G, ctx, C, h, w)); loss = MSE + VLB. AdamW, gradient
clipping, EMA, optional bf16 autocast, resume from ``latest.pt``, a JSONL log, periodic sample PNGs,
and test-split losses with the true and with shuffled actions (the gap says whether the model uses
the action at all). Launch with ``nwm train world-model CONFIG`` or ``torchrun ... -m nwm.train.world_model``.

Departure (named, measured): frames are encoded once by the autoencoder and training reads latents,
which equals the official per-step encoding for a deterministic autoencoder.
"""
from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from nwm.checkpoints import CheckpointConfig, CheckpointError, load_autoencoder, sha256
from nwm.data import actions as A
from nwm.data.datasets import TrainingDataset, TrajectorySplit
from nwm.data.transforms import images_to_tensor, tensor_to_images
from nwm.diffusion import Sampler, create_diffusion, model_sampler
from nwm.models.cdit import CDiT_models
from nwm.train.common import Run, Trainer, command_line, keyed_cache, open_split, start_run, train_loop
from nwm.train.config import DataConfig, RunConfig, TrainConfig, parse_config, parse_section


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


@dataclass(frozen=True, kw_only=True)
class CDiTConfig:
    name: str                              # a key of CDiT_models, e.g. "CDiT-Ti/2"
    latent_size: int
    latent_channels: int = 4
    context_noise_embedding: bool = False  # official: absent; true embeds each context frame's noise std
    rollout_context_noise: float = 0.0     # with it: the std a rollout adds to the frames it feeds back


@dataclass(frozen=True, kw_only=True)
class WorldModelDataConfig(DataConfig):
    context_size: int
    goals_per_obs: int
    min_offset: int
    max_offset: int
    len_traj_pred: int
    pinned_offset: int | None = None  # official: absent; an offset (the planners' 8) every window's first goal takes


@dataclass(frozen=True, kw_only=True)
class WorldModelTrainConfig(TrainConfig):
    keep_every: int | None = 5000   # milestones of a long run, to choose among on validation maps
    sample_every: int = 2000        # a PNG of EMA predictions on the test batch
    use_actions: bool = True        # false: unlabeled video, the time shift alone conditions
    context_noise: float = 0.0      # see noisy_context
    own_context: float = 0.0        # see imagined_frames
    own_context_frames: int = 4


@dataclass(frozen=True, kw_only=True)
class WorldModelConfig(RunConfig):
    autoencoder: str                       # the autoencoder checkpoint whose latents the model learns
    model: CDiTConfig
    data: WorldModelDataConfig
    train: WorldModelTrainConfig
    diffusion: dict = field(default_factory=dict)  # create_diffusion's settings
    latents_dir: str | None = None         # runs with one autoencoder may share a latent cache (default: the run's)
    from_checkpoint: str | None = None     # a fresh run starts from these (EMA) weights


def build_cdit(model: CDiTConfig, context_size: int) -> torch.nn.Module:
    return CDiT_models[model.name](context_size=context_size, input_size=model.latent_size,
                                   in_channels=model.latent_channels,
                                   context_noise_embedding=model.context_noise_embedding)


def checkpoint_config(config: dict, ae_config: dict, ae_path: str) -> dict:
    """The plain-dict config stored in our checkpoints: enough to rebuild the model for inference. ``config``
    is the run's YAML dict, stored whole as ``train_config``."""
    model = parse_section(config["model"], CDiTConfig, "model.")
    return asdict(CheckpointConfig(
        model=model.name, latent_size=model.latent_size, latent_channels=model.latent_channels,
        context_noise_embedding=model.context_noise_embedding, rollout_context_noise=model.rollout_context_noise,
        context_size=config["data"]["context_size"], image_size=config["data"]["image_size"],
        metric_waypoint_spacing=None, diffusion=config.get("diffusion", {}),
        use_actions=config["train"].get("use_actions", WorldModelTrainConfig.use_actions),
        autoencoder={**ae_config, "path": ae_path}, train_config=config))


@torch.no_grad()
def test_losses(model, diffusion, batch, seed: int = 0) -> dict:
    """Loss on a fixed batch (of the test split) with the true actions and with actions shuffled across examples."""
    x_cond, x, y, rel_t = batch
    g = torch.Generator().manual_seed(seed)
    t = torch.randint(0, diffusion.num_timesteps, (x.shape[0],), generator=g)
    noise = torch.randn(x.shape, generator=g)
    perm = torch.roll(torch.arange(x.shape[0]), 1)  # every example gets another's action
    out = {}
    for label, actions in (("test_loss", y), ("test_loss_shuffled", y[perm])):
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


# An action sensitivity under this fraction of the test loss: the model predicts as well with another example's
# actions as with its own, that is, it ignores them.
IGNORES_ACTIONS = 0.02


class WorldModelTrainer(Trainer):
    """The official objective on latent batches; the test split's fixed batch scores the EMA with true and
    with shuffled actions, and draws the sample PNGs."""
    desc = "train world model"

    def __init__(self, config: WorldModelConfig, raw: dict, run: Run):
        self.config, self.run = config, run
        self.last_sensitivity: float | None = None   # the action sensitivity at the last evaluation
        info, data = run.dist, config.data
        self.autoencoder, ae_config = load_autoencoder(config.autoencoder, run.device)
        train_split, test_split = open_split(data, "train"), open_split(data, "test")
        self.spacing = train_split.spacing
        make_ds = lambda split: TrainingDataset(split, context_size=data.context_size,
                                                len_traj_pred=data.len_traj_pred, min_offset=data.min_offset,
                                                max_offset=data.max_offset, goals_per_obs=data.goals_per_obs,
                                                pinned_offset=data.pinned_offset)
        self.generator = torch.Generator().manual_seed(config.train.seed * max(1, info.world_size) + info.rank)
        self.batches = LatentBatches(make_ds(train_split), self.latents(train_split, "train"), self.generator)
        test_batches = LatentBatches(make_ds(test_split), self.latents(test_split, "test"),
                                     torch.Generator().manual_seed(1234))
        self.test_batch = [b.to(run.device) for b in test_batches.sample(32)]
        self.model = build_cdit(config.model, data.context_size).to(run.device)
        self.ema = copy.deepcopy(self.model).requires_grad_(False).eval()
        self.diffusion = create_diffusion("", **config.diffusion)
        self.sampler = model_sampler(config.diffusion)  # the sample PNGs are drawn as the explorer draws
        self.ckpt_config = {**checkpoint_config(raw, ae_config, str(Path(config.autoencoder).resolve())),
                            "metric_waypoint_spacing": train_split.spacing}

    def latents(self, split: TrajectorySplit, name: str) -> dict[str, torch.Tensor]:
        cache_dir = Path(self.config.latents_dir or self.config.run_dir)
        return encode_split(split, self.autoencoder, self.run.device, cache=cache_dir / f"latents_{name}.pt",
                            key=f"{sha256(self.config.autoencoder)}:{len(split.names)}")

    def begin(self, step: int) -> None:
        if step == 0 and self.config.from_checkpoint:
            # a context-noise embedder the checkpoint lacks keeps its zero init
            self.start_from(self.config.from_checkpoint, "CDiT", keep_fresh="context_noise_embedder.")
        self.network = self.model
        if self.run.dist.world_size > 1:
            self.network = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[self.run.device.index] if self.run.device.type == "cuda" else None)
        self.imagination = None
        if self.config.train.own_context > 0:
            from nwm.world_model import WorldModel
            self.imagination = WorldModel(self.ema, self.autoencoder, metric_waypoint_spacing=self.spacing,
                                          diffusion_kwargs=self.config.diffusion, device=self.run.device,
                                          precision="bf16" if self.run.bf16 else "fp32",
                                          use_actions=self.config.train.use_actions)

    def loss(self, step: int):
        tc, device, info = self.config.train, self.run.device, self.run.dist
        imagine = lambda window, steps: self.imagination.rollout(  # each rank imagines with its own noise
            window, steps, seed=step * max(1, info.world_size) + info.rank).latents
        imagined = imagined_frames(tc.own_context, tc.own_context_frames, self.generator)
        x_cond, x, y, rel_t = (b.to(device) for b in self.batches.sample(tc.batch_size, imagined, imagine))
        x_cond, context_std = noisy_context(x_cond, tc.context_noise, self.generator)
        t = torch.randint(0, self.diffusion.num_timesteps, (x.shape[0],), device=device)
        kwargs = dict(y=y if tc.use_actions else None, x_cond=x_cond, rel_t=rel_t)
        if self.model.context_noise_embedder is not None:
            kwargs["context_noise"] = context_std
        return self.diffusion.training_losses(self.network_fn, x, t, kwargs)["loss"].mean(), {}

    def network_fn(self, x, t, **kwargs):
        with self.run.autocast():  # bf16 inside the network only; the losses stay in fp32
            return self.network(x, t, **kwargs).float()

    def evaluate(self) -> dict[str, float]:
        losses = test_losses(self.ema, self.diffusion, self.test_batch)
        return {**losses, "action_sensitivity": losses["test_loss_shuffled"] - losses["test_loss"]}

    def said(self, record: dict) -> str:
        """The action sensitivity (test loss with shuffled actions minus with the true ones) and its trend since
        the last evaluation; while it is near zero, that the model ignores its actions, in plain words."""
        gap, loss = record["action_sensitivity"], record["test_loss"]
        trend = "" if self.last_sensitivity is None else \
            f", {'up' if gap > self.last_sensitivity else 'down'} from {self.last_sensitivity:+.4f}"
        self.last_sensitivity = gap
        words = (f"step {record['step']}: test loss {loss:.4f}, with shuffled actions "
                 f"{record['test_loss_shuffled']:.4f}: action sensitivity {gap:+.4f} ({gap / max(loss, 1e-12):+.1%}"
                 f"{trend})")
        if gap < IGNORES_ACTIONS * loss:
            words += ("\n  the model does not use its actions yet: its loss with shuffled actions is as low as with "
                      "the true ones, so it predicts the same frame whatever the action. Early in a run this is "
                      "normal; if it lasts, train longer (or fine-tune from the shipped model), and check the "
                      "spacing and yaw with `nwm data check`.")
        return words

    def checkpoint_config(self) -> dict:
        return self.ckpt_config

    def after_step(self, step: int) -> None:
        if step % self.config.train.sample_every == 0:
            save_samples(self.config.run_dir / "samples" / f"{step:07d}.png", self.ema, self.autoencoder,
                         self.sampler, self.test_batch)


def check_autoencoder(config: WorldModelConfig) -> None:
    """Before a run starts: the autoencoder checkpoint the config names exists (its path holds the autoencoder
    run's run_name, which a rename breaks); else a sentence naming the line and the runs that do exist."""
    path = Path(config.autoencoder)
    if path.is_file():
        return
    found = sorted(str(p) for p in Path(config.results_dir).glob("*/checkpoints/latest.pt"))
    hint = (f"the runs under {config.results_dir}/ that have one: {', '.join(found)}" if found else
            f"no run under {config.results_dir}/ has one yet: train the autoencoder first")
    raise CheckpointError(f"{config.config_file or 'the config'}: `autoencoder: {config.autoencoder}` names no "
                          f"checkpoint (the path holds the autoencoder run's run_name: renamed?); {hint}.")


def train(config: dict, max_steps: int | None = None, progress: bool = True) -> Path:
    typed = parse_config(config, WorldModelConfig)
    check_autoencoder(typed)
    run = start_run(typed, distributed=True)
    latest = train_loop(WorldModelTrainer(typed, config, run), run, typed.train, max_steps, progress)
    if run.dist.world_size > 1:
        torch.distributed.destroy_process_group()
    return latest


def main(argv=None):
    command_line(train, "Train a CDiT world model (torchrun-ready).", argv)


if __name__ == "__main__":
    main()
