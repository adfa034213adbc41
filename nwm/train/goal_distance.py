"""Train the goal distance (:mod:`nwm.models.goal_distance`), the learned planning energy, on an embedded world.

Data: pairs of views drawn by the world's renderer (:class:`nwm.worlds.dataset.DatasetTruth`'s settings), encoded
by the shipped autoencoder. A goal is either a recorded pose of the training split, ``goal_offset`` frames after a
random frame as a navigation goal is, or (a share ``extra_share``) a free pose of one of ``extra_maps`` maps made for
the pairs only: train-seed maps of their own seed block, never a validation or test map. The world model's 24
training maps alone let the network learn the maps by heart (train loss 0.05, test-map error flat at 1.1 m). Its
candidate is a random free pose near it (a disc of ``radius`` metres, a yaw spread of ``yaw_std``: where a
planner's candidates end) or, with probability ``on_trajectory`` where there is a trajectory, a recorded pose up to
``goal_offset`` frames before or after it. The target is the goal's pose in the candidate's frame. The pairs are
made once and cached by what made them.

Or, with an ``imagined`` section, the pairs a planner meets (:mod:`nwm.train.imagined_pairs`): pools of the
policy's candidates toward explored goals on maps made for the pairs, each candidate's last frame imagined by the
world model ``world_model``; held-out pools on maps of another seed block score the EMA.

Loss: smooth L1 on (dx, dy, sin dyaw, cos dyaw). The candidate latents get Gaussian noise of a random share of
``latent_noise`` per example: the world model's imagined latents are less clean than encoded renders. With
pools, batches are whole pools and ``rank_weight`` adds a ranking loss within each (a planner only ever compares
candidates of one pool): a logistic loss on every pair of candidates whose true distances to the goal differ by
more than ``rank_margin``. The test pairs score the EMA: the mean position error and the Spearman correlation of
the predicted with the true distance (within each pool, averaged, where there are pools), the property a planner
needs.
"""
from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from nwm.checkpoints import load_autoencoder, sha256
from nwm.data import actions as A
from nwm.data.transforms import images_to_tensor
from nwm.models.goal_distance import GoalDistance, pose_target
from nwm.planning.energy import make_similarity
from nwm.planning.navigation_rows import spearman
from nwm.train.common import Run, Trainer, command_line, keyed_cache, open_split, start_run, train_loop
from nwm.train.config import RunConfig, TrainConfig, parse_config
from nwm.train.imagined_pairs import ImaginedPairsConfig, imagine_pairs
from nwm.worlds import WorldMap, make_map, render
from nwm.worlds.dataset import DatasetTruth, split_maps

CHUNK = 256  # pairs drawn per trajectory pick: one random number stream per chunk


@dataclass(frozen=True, kw_only=True)
class PairsConfig:
    train: int = 40000               # training pairs
    test: int = 4000                 # test-split pairs (its maps only)
    goal_offset: int = 8             # frames from a random frame to its goal, as in the navigation set
    radius: float = 2.5              # m: candidates near the goal, uniform over this disc
    yaw_std: float = 0.8             # rad: their yaw's spread about the goal's
    on_trajectory: float = 0.3       # share of candidates that are recorded poses near the goal's
    clearance: float = 0.15          # m: candidates keep this far from walls and pillars
    extra_maps: int = 0              # more maps, made for the pairs only: train-seed maps of their own seed block
    extra_map_seed: int = 3          # that block (``nwm.worlds.dataset.split_maps``; the world model's is 0)
    extra_share: float = 0.5         # share of the pairs drawn in the extra maps, at free poses


@dataclass(frozen=True, kw_only=True)
class GoalDistanceModelConfig:
    width: int = 64
    hidden: int = 256


@dataclass(frozen=True, kw_only=True)
class GoalDistanceTrainConfig(TrainConfig):
    # a short regression from scratch: cosine with warm-up, weight decay, a fast EMA that ramps in
    lr_schedule: str = "cosine"
    warmup: int = 100
    weight_decay: float = 1e-4
    ema_decay: float = 0.999
    ema_warmup: bool = True
    latent_noise: float = 0.1        # the largest std of the noise added to candidate latents
    rank_weight: float = 0.0         # the within-pool ranking loss's weight (imagined pairs only)
    rank_margin: float = 0.1         # m: pairs whose true distances differ by less are not ranked


@dataclass(frozen=True, kw_only=True)
class GoalDistanceConfig(RunConfig):
    autoencoder: str                 # whose latents the goal distance reads (the shipped world model's)
    pairs: PairsConfig = field(default_factory=PairsConfig)
    imagined: ImaginedPairsConfig | None = None  # set: imagined pairs instead of rendered ones
    world_model: str = "embedded-ti"  # the shipped world model that imagines them (and its policy, NoMaD)
    model: GoalDistanceModelConfig = field(default_factory=GoalDistanceModelConfig)
    train: GoalDistanceTrainConfig


def pair_maps(split, truth: DatasetTruth, pairs: PairsConfig) -> dict[str, WorldMap]:
    """Every map pairs are drawn in, by name: those of ``split``'s trajectories and the ``extra_maps``."""
    maps = {truth.world_map(name).name: truth.world_map(name) for name in split.names}
    extra = split_maps("train", pairs.extra_maps, pairs.extra_map_seed) if pairs.extra_maps else []
    return {**maps, **{m.name: m for m in (make_map(family, seed) for family, seed in extra)}}


def draw_pairs(split, truth: DatasetTruth, pairs: PairsConfig, n: int, seed: int,
               extra: dict[str, WorldMap] | None = None) -> dict[str, np.ndarray]:
    """``n`` (candidate pose, goal pose) pairs (n, 3) each, world frame, and the name of the map of each. A chunk's
    goals are recorded poses of one of ``split``'s trajectories, or with probability ``extra_share`` free poses of
    one of the ``extra`` maps (no trajectories there: none of its candidates is a recorded pose)."""
    names = [m for m in split.names if split.length(m) > 2 * pairs.goal_offset]
    extra = extra or {}
    candidates, goals, map_names = [], [], []
    chunk = 0
    while sum(len(c) for c in candidates) < n:
        rng = np.random.default_rng([seed, chunk])
        chunk += 1
        if extra and rng.random() < pairs.extra_share:
            world_map = list(extra.values())[rng.integers(len(extra))]
            goal = world_map.sample_free_poses(CHUNK, rng, clearance=2 * pairs.clearance)
            recorded = None
        else:
            name = names[rng.integers(len(names))]
            world_map, poses = truth.world_map(name), split.poses[name]
            t = rng.integers(0, len(poses) - pairs.goal_offset, CHUNK) + pairs.goal_offset  # the goals' frames
            goal = poses[t]
            recorded = poses[np.clip(t + rng.integers(-pairs.goal_offset, pairs.goal_offset + 1, CHUNK), 0,
                                     len(poses) - 1)]
        r, heading = pairs.radius * np.sqrt(rng.random(CHUNK)), rng.uniform(-np.pi, np.pi, CHUNK)
        candidate = A.compose(goal, np.stack([r * np.cos(heading), r * np.sin(heading),
                                              rng.normal(0, pairs.yaw_std, CHUNK)], 1))
        if recorded is not None:
            candidate = np.where((rng.random(CHUNK) < pairs.on_trajectory)[:, None], recorded, candidate)
        keep = world_map.is_free(candidate[:, :2], pairs.clearance)
        candidates.append(candidate[keep])
        goals.append(goal[keep])
        map_names += [world_map.name] * int(keep.sum())
    return {"candidate": np.concatenate(candidates)[:n], "goal": np.concatenate(goals)[:n],
            "map": np.array(map_names[:n])}


@torch.no_grad()
def encode_pairs(split, truth: DatasetTruth, autoencoder, pairs: PairsConfig, n: int, seed: int,
                 extra_maps: bool = True) -> dict:
    """Latents of both views (n, C, h, w) in float16 and the goal's pose in the candidate's frame (n, 3)."""
    from tqdm.auto import tqdm
    maps = pair_maps(split, truth, pairs if extra_maps else dataclasses.replace(pairs, extra_maps=0))
    own = {truth.world_map(name).name for name in split.names}
    drawn = draw_pairs(split, truth, pairs, n, seed, {k: m for k, m in maps.items() if k not in own})
    size = autoencoder.image_size
    latents = {"candidate": [], "goal": []}
    for name in tqdm(np.unique(drawn["map"]), desc="rendering pairs", unit="map"):
        rows = np.flatnonzero(drawn["map"] == name)
        for key in latents:
            views = images_to_tensor(render(maps[name], drawn[key][rows], size=size, **truth.render_settings))
            latents[key].append((rows, autoencoder.encode(views).half()))
    out = {}
    for key, parts in latents.items():
        z = torch.empty(n, *parts[0][1].shape[1:], dtype=torch.float16)
        for rows, part in parts:
            z[torch.from_numpy(rows)] = part
        out[key] = z
    out["relative"] = torch.from_numpy(A.relative_pose(drawn["candidate"], drawn["goal"])).float()
    return out


def rendered_pairs(config: GoalDistanceConfig, run_dir: Path, autoencoder_sha256: str) -> tuple[dict, dict]:
    """Rendered pairs (:func:`encode_pairs`) of the training maps and of the test split's, cached in ``run_dir``."""
    autoencoder, _ = load_autoencoder(config.autoencoder)
    truth = DatasetTruth(config.data.root)
    return tuple(
        keyed_cache(run_dir / f"pairs_{split}.pt", f"{autoencoder_sha256} {config.pairs} {split}",
                    lambda: encode_pairs(open_split(config.data, split, preload=False), truth, autoencoder,
                                         config.pairs, n, seed, extra_maps=split == "train"))
        for split, n, seed in (("train", config.pairs.train, config.train.seed), ("test", config.pairs.test, 1)))


def imagined_pairs(config: GoalDistanceConfig, run_dir: Path, autoencoder_sha256: str) -> tuple[dict, dict]:
    """Imagined pools (:mod:`nwm.train.imagined_pairs`): the training ones on maps of the ``map_seed`` block, the
    held-out ones of ``test_map_seed``'s, cached in ``run_dir`` by the weights and settings that made them."""
    from nwm.checkpoints import resolve_shipped
    from nwm.planning.policy import load_policy
    from nwm.world_model import WorldModel
    imagined, components = config.imagined, resolve_shipped(config.world_model)["components"]
    if components["autoencoder"]["sha256"] != autoencoder_sha256:
        raise ValueError(f"autoencoder {config.autoencoder} is not world model {config.world_model}'s: the goal "
                         "distance must read the latents that model imagines")
    wm = WorldModel.from_shipped(config.world_model)
    policy = load_policy(spacing=wm.spacing, horizon=imagined.goal_offset)
    truth = DatasetTruth(config.data.root)
    sampler = wm.sampler()  # what imagine_pairs imagines with
    key = (f"{components['world_model']['sha256']} {autoencoder_sha256} {policy.name} {imagined} "
           f"{truth.render_settings} {sampler.kind} {sampler.steps} {sampler.timestep_spacing}")
    out = []
    for split, n, block, seed in (("train", imagined.examples, imagined.map_seed, config.train.seed),
                                  ("test", imagined.test_examples, imagined.test_map_seed, 1)):
        maps = [make_map(family, map_seed) for family, map_seed in split_maps("train", imagined.maps, block)]
        make = lambda: imagine_pairs(wm, policy, maps, truth.render_settings, imagined, range(n), seed)
        out.append(keyed_cache(run_dir / f"imagined_{split}.pt", f"{key} {split} seed {seed}", make))
    return tuple(out)


def pool_ranking_loss(predicted: torch.Tensor, true: torch.Tensor, pools: torch.Tensor, margin: float) -> torch.Tensor:
    """Mean logistic loss softplus(d_i - d_j) over the pairs of one pool whose true distances to the goal order
    them (true_i + margin < true_j): it asks the nearer candidate to be predicted nearer. 0 without such pairs."""
    ordered = (pools[:, None] == pools[None, :]) & (true[:, None] + margin < true[None, :])
    if not ordered.any():
        return predicted.sum() * 0
    return F.softplus(predicted[:, None] - predicted[None, :])[ordered].mean()


def pool_spearman(values: np.ndarray, true: np.ndarray, pools: np.ndarray) -> float:
    """The Spearman correlation of ``values`` with ``true`` within each pool, averaged over the pools."""
    return float(np.mean([spearman(values[pools == k], true[pools == k]) for k in np.unique(pools)]))


class GoalDistanceTrainer(Trainer):
    """Random pairs of the training maps, or whole imagined pools; held-out pairs score the EMA."""
    desc = "train goal distance"

    def __init__(self, config: GoalDistanceConfig, run: Run):
        self.config, self.run = config, run
        torch.manual_seed(config.train.seed)
        self.autoencoder_sha256 = sha256(config.autoencoder)
        self.train_pairs, self.test_pairs = (imagined_pairs(config, run.dir, self.autoencoder_sha256) if config.imagined
                                             else rendered_pairs(config, run.dir, self.autoencoder_sha256))
        pools = self.train_pairs.get("pool")  # pools are contiguous and all one size (imagine_pairs)
        self.pool_size = None if pools is None else int((pools == pools[0]).sum())
        channels, size = self.train_pairs["candidate"].shape[1:3]
        self.model = GoalDistance(channels, size, config.model.width, config.model.hidden).to(run.device)
        self.ema = copy.deepcopy(self.model).requires_grad_(False)
        self.generator = torch.Generator().manual_seed(config.train.seed)

    def batch(self) -> torch.Tensor:
        """Indices of a batch: random pairs, or whole random pools where the pairs come in pools."""
        pairs, size, pool = self.train_pairs, self.config.train.batch_size, self.pool_size
        if pool is None:
            return torch.randint(len(pairs["relative"]), (size,), generator=self.generator)
        first = pool * torch.randint(len(pairs["pool"]) // pool, (max(1, size // pool),), generator=self.generator)
        return (first[:, None] + torch.arange(pool)).flatten()

    def loss(self, step: int):
        tc, pairs = self.config.train, self.train_pairs
        i = self.batch()
        candidate = pairs["candidate"][i].float()
        noise_std = tc.latent_noise * torch.rand(len(i), 1, 1, 1, generator=self.generator)
        candidate = candidate + noise_std * torch.randn(candidate.shape, generator=self.generator)
        with self.run.autocast():
            pred = self.model(candidate.to(self.run.device), pairs["goal"][i].float().to(self.run.device)).float()
        relative = pairs["relative"][i].to(self.run.device)
        regression = F.smooth_l1_loss(pred, pose_target(relative))
        if not tc.rank_weight or self.pool_size is None:
            return regression, {}
        ranking = pool_ranking_loss(pred[:, :2].norm(dim=1), relative[:, :2].norm(dim=1),
                                    pairs["pool"][i].to(self.run.device), tc.rank_margin)
        extras = {"regression": float(regression.detach()), "ranking": float(ranking.detach())}
        return regression + tc.rank_weight * ranking, extras

    @torch.no_grad()
    def evaluate(self) -> dict[str, float]:
        pairs = self.test_pairs
        pred = torch.cat([self.ema(pairs["candidate"][j:j + 512].float(), pairs["goal"][j:j + 512].float())
                          for j in range(0, len(pairs["relative"]), 512)])
        true_xy = pairs["relative"][:, :2]
        predicted, true = pred[:, :2].norm(dim=1).numpy(), true_xy.norm(dim=1).numpy()
        metrics = {"test_position_error_m": float((pred[:, :2] - true_xy).norm(dim=1).mean()),
                   "test_distance_spearman": spearman(predicted, true)}
        if "pool" in pairs:
            pools = pairs["pool"].numpy()
            latent_mse = -make_similarity("latent")(pairs["candidate"], pairs["goal"]).numpy()  # the default energy
            metrics["test_pool_spearman"] = pool_spearman(predicted, true, pools)
            metrics["test_pool_spearman_latent_mse"] = pool_spearman(latent_mse, true, pools)
        return metrics

    def checkpoint_config(self) -> dict:
        return {"goal_distance": self.ema.config(), "autoencoder_sha256": self.autoencoder_sha256}


def train(config: dict, max_steps: int | None = None, progress: bool = True) -> Path:
    typed = parse_config(config, GoalDistanceConfig)
    run = start_run(typed)
    return train_loop(GoalDistanceTrainer(typed, run), run, typed.train, max_steps, progress)


def main(argv=None):
    command_line(train, "Train the goal distance, a learned planning energy, on an embedded world.", argv)


if __name__ == "__main__":
    main()
