"""Policies that propose trajectories for the world model to rank (paper Table 2: NWM + NoMaD x16 / x32).

A *policy* here is what :func:`nwm.planning.ranking.rank_policy_samples` takes: ``policy(n, generator)``
-> metric waypoints (n, T, 2) in the start frame; both policies here also map points of their latent space
(``noise_dim`` standard normals) to the samples they become (``from_noise``), where CEM's ``policy_noise``
parameterisation searches. A *policy source* makes one for an example:
``source(context_images (1, ctx, 3, H, W), goal_image (1, 3, H, W)) -> policy``, and says what it is
(``name``, ``uses_goal``, ``fallback``). Two sources:

- :class:`NoMaDPolicy` — a NoMaD model (:mod:`nwm.models.nomad`), goal-conditioned;
- :class:`RandomSmoothPolicy` — the fallback when no NoMaD checkpoint is present: goal-blind, map-blind
  random smooth paths like the embedded world's exploration (speed about one spacing per frame drifting
  +-30 %, a slowly wandering turn rate). It is NOT NoMaD; a table made with it says so.

This module also owns NoMaD's unit conversions (normalised per-step deltas <-> waypoints in spacing units,
NoMaD's ``get_action``, via the one owner of the action convention ``nwm.data.actions``) and NoMaD
checkpoint loading (strict, weights only), so that ``nwm/models/nomad.py`` stays pure torch.
"""
from __future__ import annotations

import math
from pathlib import Path

import torch

from nwm.checkpoints import SHIPPED_DIR, check_state_dict, load_checkpoint, model_state_dict, strip_prefixes
from nwm.data import actions as A
from nwm.models.nomad import IGNORABLE_KEYS, PRESETS, NoMaD
from nwm.worlds.explore import MAX_TURN, SPEED_FACTOR_RANGE, WANDER_DECAY, WANDER_STD

DEFAULT_NOMAD = SHIPPED_DIR / "nomad-tiny" / "nomad.pt"  # where a shipped tiny NoMaD is looked for


# ------------------------------------------------------------------------------------------ units

def deltas_to_waypoints(normalised_deltas: torch.Tensor) -> torch.Tensor:
    """Normalised per-step deltas (..., T, 2) in [-1, 1] -> waypoints (..., T, 2) in spacing units."""
    return A.unnormalize_xy(normalised_deltas).cumsum(-2)


def waypoints_to_deltas(waypoints: torch.Tensor) -> torch.Tensor:
    """Waypoints (..., T, 2) in spacing units -> normalised per-step deltas (NoMaD's training target)."""
    return A.normalize_xy(torch.diff(waypoints, dim=-2, prepend=torch.zeros_like(waypoints[..., :1, :])))


def waypoints_to_metric(waypoints: torch.Tensor, spacing: float) -> torch.Tensor:
    """Waypoints in spacing units -> metres, with the dataset's metric_waypoint_spacing (0.25 m: RECON and
    the embedded world). The official deploy scales by max_v / rate instead (0.05 m on the LoCoBot)."""
    return waypoints * spacing


def sample_waypoints(model: NoMaD, context_images, goal_image=None, n_samples: int = 8, generator=None, noise=None):
    """NoMaD samples as waypoints (B, n, T, 2) in spacing units, in the frame of the current observation
    (``noise``: the diffusion's draws, as ``NoMaD.sample_deltas`` takes them)."""
    return deltas_to_waypoints(model.sample_deltas(context_images, goal_image, n_samples, generator, noise))


class NoMaDSampler:
    """A policy for :func:`~nwm.planning.ranking.rank_policy_samples` for ONE context (1, C+1, 3, H, W) and
    goal (1, 3, H, W) or None (explore): ``sampler(n, generator)`` -> metric waypoints (n, T, 2).
    ``from_noise(z)`` maps points of the diffusion's latent space (n, ``noise_dim``), standard normal under
    the policy, to the samples they denoise to, for CEM in that space (``parameterisation="policy_noise"``)."""

    def __init__(self, model: NoMaD, context_images, goal_image=None, spacing: float = 0.25):
        self.model, self.context_images, self.goal_image, self.spacing = model, context_images, goal_image, spacing
        self.noise_dim = math.prod(model.noise_shape)

    def __call__(self, n: int, generator: torch.Generator | None = None, noise=None) -> torch.Tensor:
        waypoints = sample_waypoints(self.model, self.context_images, self.goal_image, n, generator, noise)
        return waypoints_to_metric(waypoints[0], self.spacing)

    def from_noise(self, z: torch.Tensor) -> torch.Tensor:
        noise = z.reshape(-1, *self.model.noise_shape).to(device=self.context_images.device, dtype=torch.float32)
        return self(len(noise), noise=noise)


# ---------------------------------------------------------------------------------------- sources

class NoMaDPolicy:
    """A goal-conditioned NoMaD as a policy source. It takes the last C+1 of the context frames."""

    uses_goal, fallback = True, False

    def __init__(self, model: NoMaD, spacing: float, name: str = "NoMaD"):
        self.model, self.spacing, self.name = model.eval(), float(spacing), name
        self.horizon = model.len_traj_pred

    def __call__(self, context_images: torch.Tensor, goal_image: torch.Tensor | None):
        frames = self.model.context_size + 1
        if context_images.shape[1] < frames:
            raise ValueError(f"{self.name} needs {frames} context frames, the example has {context_images.shape[1]}")
        device = next(self.model.parameters()).device
        goal_image = None if goal_image is None else goal_image.to(device)
        return NoMaDSampler(self.model, context_images[:, -frames:].to(device), goal_image, self.spacing)


class RandomSmoothPolicy:
    """Goal-blind fallback: random smooth paths of ``horizon`` steps (no map, no goal, no learning).

    Per sample, the speed factor f starts uniform in [0.7, 1.3] and random-walks (std 0.06 per step,
    clipped to [0.7, 1.3]); the turn rate w follows w <- 0.85 w + N(0, 0.07), clipped to +-0.35 rad per
    step, starting from N(0, 0.15): the exploration policy's wander (``nwm.worlds.explore``) without its
    obstacle avoidance. Each step drives f x spacing along the arc's mean heading and turns by w.
    """

    uses_goal, fallback = False, True
    name = "random-smooth fallback (goal-blind)"

    def __init__(self, spacing: float, horizon: int = 8):
        self.spacing, self.horizon = float(spacing), int(horizon)

    def __call__(self, context_images=None, goal_image=None):
        return SmoothSampler(self.spacing, self.horizon)


class SmoothSampler:
    """The fallback's policy for one example (it ignores the context and the goal), as :class:`NoMaDSampler`:
    :class:`RandomSmoothPolicy`'s random walk, a function of its standard normals (``from_noise``)."""

    def __init__(self, spacing: float, horizon: int):
        self.spacing, self.horizon = spacing, horizon
        self.noise_dim = 2 + 2 * horizon  # the start's speed factor and turn rate, then each step's two increments

    def __call__(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        return self.from_noise(torch.randn(n, self.noise_dim, generator=generator, dtype=torch.float64))

    def from_noise(self, z: torch.Tensor) -> torch.Tensor:
        """Standard normals (n, ``noise_dim``) -> metric waypoints (n, T, 2), so CEM's ``policy_noise``
        parameterisation runs without a NoMaD too. The start's speed factor is the normal's quantile in
        [0.7, 1.3]: uniform, as the policy's description says."""
        z = torch.as_tensor(z, dtype=torch.float64)
        lo, hi = SPEED_FACTOR_RANGE
        f = lo + (hi - lo) * torch.special.ndtr(z[:, 0])
        w = (0.15 * z[:, 1]).clamp(-MAX_TURN, MAX_TURN)
        steps = []
        for i in range(self.horizon):
            f = (f + 0.06 * z[:, 2 + 2 * i]).clamp(lo, hi)
            w = (WANDER_DECAY * w + WANDER_STD * z[:, 3 + 2 * i]).clamp(-MAX_TURN, MAX_TURN)
            d = f * self.spacing
            steps.append(torch.stack([d * torch.cos(w / 2), d * torch.sin(w / 2), w], -1))
        poses = A.integrate(torch.zeros(len(z), 3, dtype=torch.float64), torch.stack(steps, 1))
        return poses[..., :2].float()


def load_policy(path=None, *, spacing: float, horizon: int = 8, device="cpu"):
    """The policy source for planning: the NoMaD at ``path``, else the shipped tiny NoMaD
    (``checkpoints/nomad-tiny/nomad.pt``) when present, else :class:`RandomSmoothPolicy` (flagged
    ``fallback``). A ``path`` that does not exist is an error, never a silent fallback."""
    if path is not None and not Path(path).is_file():
        raise FileNotFoundError(f"no NoMaD checkpoint at {path}; train one with `nwm train policy "
                                "configs/embedded_nomad.yaml`, or leave the path out to use the fallback policy")
    path = Path(path) if path is not None else (DEFAULT_NOMAD if DEFAULT_NOMAD.is_file() else None)
    if path is None:
        return RandomSmoothPolicy(spacing, horizon)
    model = load_nomad(path).to(device)
    if model.len_traj_pred != horizon:
        raise ValueError(f"the NoMaD at {path} predicts {model.len_traj_pred} waypoints, the evaluation needs {horizon}")
    return NoMaDPolicy(model, spacing, name=f"NoMaD ({model.config['preset']}, {path.name})")


# ---------------------------------------------------------------------------------------- loading

def load_nomad_state_dict(model: NoMaD, state_dict: dict) -> NoMaD:
    """Strict load after stripping ``module.``/``_orig_mod.``; only the never-used keys (``*._fc.*``,
    ``sa_layer``, the recomputable ``pos_enc``) may be absent. Anything else raises CheckpointError."""
    state = strip_prefixes(state_dict)
    for key, value in model.state_dict().items():
        if key not in state and any(p.search(key) for p in IGNORABLE_KEYS):
            state[key] = value
    check_state_dict(model, state, f"NoMaD ({model.config['preset']} preset)")
    model.load_state_dict(state, strict=True)
    return model


def load_nomad(path, preset: str | None = None, use_ema: bool = True, **overrides) -> NoMaD:
    """An official ``nomad.pth`` (a plain state dict: preset 'official' by default) or one of ours
    (``model``/``ema`` + ``config``; keys of the config that are not NoMaD settings, such as the
    training config, are ignored), loaded safely (weights only) and strictly, in eval mode."""
    ckpt = load_checkpoint(path)
    config = dict(ckpt.get("config") or {})
    preset = preset or config.get("preset", "official")
    if preset not in PRESETS:
        raise ValueError(f"unknown NoMaD preset {preset!r} in {path}; choose one of {sorted(PRESETS)}")
    settings = {k: tuple(v) if isinstance(v, list) else v for k, v in config.items() if k in PRESETS[preset]}
    model = NoMaD(preset, **{**settings, **overrides})
    return load_nomad_state_dict(model, model_state_dict(ckpt, use_ema=use_ema)).eval()
