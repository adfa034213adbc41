"""A small sampler interface for rollouts: (kind, steps, eta) on top of a respaced diffusion."""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import torch

SAMPLERS = ("ddpm", "ddim")
TIMESTEP_SPACINGS = ("leading", "trailing")


@dataclass(frozen=True)
class Sampler:
    """``ddpm``: ancestral with the learned variance (official, 250 steps); ``ddim``: eta = 0 by default.

    ``timestep_spacing`` picks which of the 1000 training steps the sampler visits. ``leading`` is DiT's
    respacing (official): DDIM keeps an integer stride from step 0, so few steps start below the last one
    (DDIM 2 visits 500 and 0) from pure noise the model was trained to see only at step 999. ``trailing``
    (a departure) strides down from step 999 instead (DDIM 2 visits 999 and 499).

    ``diffusion_kwargs`` are the model's training-time settings (e.g. ``predict_v``) passed to
    ``create_diffusion``, so the sampler interprets the model's output the way it was trained.
    """

    kind: str = "ddpm"
    steps: int = 250
    eta: float = 0.0
    timestep_spacing: str = "leading"
    diffusion_kwargs: tuple = field(default=())  # sorted (key, value) pairs: keeps the dataclass hashable

    def __post_init__(self):
        if self.kind not in SAMPLERS:
            raise ValueError(f"unknown sampler {self.kind!r}; choose one of {SAMPLERS}")
        if self.timestep_spacing not in TIMESTEP_SPACINGS:
            raise ValueError(f"unknown timestep spacing {self.timestep_spacing!r}; choose one of {TIMESTEP_SPACINGS}")
        # One trailing step is the model's single prediction of x_0 from pure noise (its conditional mean
        # under the training loss); one leading step would visit t = 0 only, from pure noise.
        lowest = 1 if self.timestep_spacing == "trailing" else 2
        if not lowest <= self.steps <= 1000:
            raise ValueError(f"steps must be in {lowest}..1000 with {self.timestep_spacing} spacing, got {self.steps}")
        if not 0.0 <= self.eta <= 1.0:
            raise ValueError(f"eta must be in [0, 1], got {self.eta}")

    @property
    def respacing(self) -> str:
        if self.timestep_spacing == "trailing":
            return f"trailing{self.steps}"
        # DDIM prefers an exact integer stride ("ddim10"); fall back to even spacing when none exists.
        if self.kind == "ddim" and any(len(range(0, 1000, s)) == self.steps for s in range(1, 1000)):
            return f"ddim{self.steps}"
        return str(self.steps)

    @cached_property
    def diffusion(self):
        from . import create_diffusion
        return create_diffusion(self.respacing, **dict(self.diffusion_kwargs))

    def sample(self, denoise, x_T, noise=None, callback=None):
        """Denoise ``x_T`` to x_0. ``denoise(x, t)`` returns the model output for original step indices;
        ``noise()`` returns fresh noise shaped like x (per-candidate generators keep batches reproducible)."""
        diffusion = self.diffusion
        noise = noise or (lambda: torch.randn_like(x_T))
        stochastic = self.kind == "ddpm" or self.eta > 0
        x = x_T
        for i in reversed(range(diffusion.num_timesteps)):
            t = torch.full((x.shape[0],), i, device=x.device, dtype=torch.long)
            eps_noise = noise() if stochastic and i > 0 else None
            if self.kind == "ddpm":
                out = diffusion.p_sample(denoise, x, t, clip_denoised=False, noise=eps_noise
                                         if eps_noise is not None else torch.zeros_like(x))
            else:
                out = diffusion.ddim_sample(denoise, x, t, clip_denoised=False, eta=self.eta, noise=eps_noise)
            x = out["sample"]
            if callback is not None:
                callback(i, out)
        return x
