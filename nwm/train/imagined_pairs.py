"""Imagined pairs for the goal distance: the world model's own view of where a candidate ends, beside the goal.

A planner compares the world model's imagined last frame with the goal image. Trained on encoded renders
(``nwm.train.goal_distance``), the goal distance then met latents it had never seen and separated NoMaD's
samples worse than latent MSE (validation Spearman 0.05-0.09 vs 0.22). Here the candidate side of every pair is
what a planner would score:

1. a trajectory explored (``nwm.worlds.explore``) on a map the world model never saw (train-seed maps of their own
   seed block, never a validation or test map); of ``draws`` explored, the least forward-predictable is kept, as
   the navigation set keeps its examples (``nwm.planning.navigation_set``);
2. its ``context_size`` frames and the frame ``goal_offset`` after the last are rendered with the dataset's
   settings and encoded;
3. a pool of ``pool`` candidates: the policy's samples toward that goal and, a share ``perturbed_share``, samples
   moved by Gaussian noise of the pool's per-step spread (where CEM's later populations lie);
4. the world model imagines each candidate's last frame in one prediction (time skip ``goal_offset``, as the
   planners do), and the target is the goal's pose in the candidate's true final frame.

Pairs keep their pool's index, so a loss can rank candidates within a pool, which is what a planner asks.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from nwm.data import actions as A
from nwm.data.transforms import images_to_tensor
from nwm.planning import constraints as C
from nwm.planning.energy import derive_seed, poses_of
from nwm.planning.navigation_set import forward_prediction_error
from nwm.worlds import WorldMap, explore, render


@dataclass(frozen=True, kw_only=True)
class ImaginedPairsConfig:
    examples: int = 1500             # pools of training pairs (examples x pool pairs)
    test_examples: int = 100         # held-out pools, on maps of another seed block
    pool: int = 32                   # candidates per example
    perturbed_share: float = 0.5     # share of a pool moved off the policy's samples
    draws: int = 4                   # trajectories explored per example; the least forward-predictable is kept
    maps: int = 200                  # maps of the training pools (train seeds of block ``map_seed``)
    map_seed: int = 3
    test_map_seed: int = 4           # the held-out pools' block
    goal_offset: int = 8


def explored_example(world_map: WorldMap, rng: np.random.Generator, context_size: int, goal_offset: int,
                     spacing: float, draws: int) -> np.ndarray:
    """World poses (context_size + goal_offset, 3) of one explored stretch: the context, then the path to the
    goal; of ``draws`` stretches, the one that moving straight ahead predicts worst."""
    paths = explore(world_map, draws, context_size + goal_offset, rng)
    start = paths[:, context_size - 1]
    future = [A.to_spacing_units(A.relative_pose(s, p[context_size:]), spacing) for s, p in zip(start, paths)]
    return paths[int(np.argmax([forward_prediction_error(f) for f in future]))]


def perturb(steps: torch.Tensor, share: float, generator: torch.Generator) -> torch.Tensor:
    """Replace the last ``share`` of a pool (n, T, 3) by random members plus noise of the pool's per-step std."""
    n = steps.shape[0]
    k = int(round(share * n))
    if k == 0 or n < 2:
        return steps
    base = steps[torch.randint(n, (k,), generator=generator)]
    noise = torch.randn(base.shape, generator=generator) * steps.std(0, keepdim=True)
    return torch.cat([steps[:n - k], base + noise])


@torch.no_grad()
def imagine_pool(wm, policy_source, world_map: WorldMap, path: np.ndarray, render_settings: dict,
                 config: ImaginedPairsConfig, sampler, seed: int) -> dict:
    """One example's pairs: imagined final latents (pool, C, h, w), the goal latent (C, h, w) and the goal's
    pose in each candidate's true final frame (pool, 3)."""
    ctx = wm.context_size
    views = images_to_tensor(render(world_map, np.concatenate([path[:ctx], path[-1:]]), size=wm.autoencoder.image_size,
                                    **render_settings))
    context_images, goal_image = views[:ctx][None], views[-1:]
    generator = torch.Generator().manual_seed(derive_seed(seed, 0))
    _, steps = C.policy_steps(policy_source(context_images, goal_image)(config.pool, generator), config.pool)
    steps = perturb(steps, config.perturbed_share, generator)
    context = wm.encode(context_images)
    rollout = wm.rollout(context.expand(config.pool, *context.shape[1:]), steps, sampler, seed=derive_seed(seed, 1),
                         time_skip=config.goal_offset)
    relative, _ = poses_of(steps)
    final = A.compose(np.broadcast_to(path[ctx - 1], (config.pool, 3)), relative[:, -1].double().numpy())
    return {"candidate": rollout.latents[:, -1].half(), "goal": wm.encode(goal_image)[0].half(),
            "relative": torch.from_numpy(A.relative_pose(final, np.broadcast_to(path[-1], final.shape))).float()}


def imagine_pairs(wm, policy_source, maps: list[WorldMap], render_settings: dict, config: ImaginedPairsConfig,
                  examples: range, seed: int, progress: bool = True) -> dict:
    """The pools numbered ``examples`` (:func:`imagine_pool`; pool k depends on ``seed`` and k only, so ranges
    can be made apart and joined) on random ``maps``: candidate and goal latents (N, C, h, w) in float16, the
    goal's pose in each candidate's frame (N, 3) and each pair's pool number (N,)."""
    from tqdm.auto import tqdm
    sampler = wm.sampler()
    parts = []
    for k in tqdm(examples, desc="imagining pairs", unit="pool", disable=not progress):
        rng = np.random.default_rng([seed, k])
        world_map = maps[int(rng.integers(len(maps)))]
        path = explored_example(world_map, rng, wm.context_size, config.goal_offset, wm.spacing, config.draws)
        parts.append(imagine_pool(wm, policy_source, world_map, path, render_settings, config, sampler,
                                  derive_seed(seed, k)))
    return {"candidate": torch.cat([p["candidate"] for p in parts]),
            "goal": torch.cat([p["goal"].expand_as(p["candidate"]) for p in parts]),
            "relative": torch.cat([p["relative"] for p in parts]),
            "pool": torch.tensor(list(examples)).repeat_interleave(config.pool)}
