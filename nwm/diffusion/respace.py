"""Timestep respacing: sample with a subset of the 1000 training steps (DiT's ``respace``)."""
from __future__ import annotations

import numpy as np
import torch

from .gaussian_diffusion import GaussianDiffusion


def space_timesteps(num_timesteps: int, section_counts) -> set[int]:
    """The steps to keep: "250" (evenly strided over sections), "10,15,20" (per section), "ddim10"
    (exact integer stride from step 0, as DDIM uses), "trailing10" (evenly strided down from the last step,
    so sampling starts where training put pure noise: Lin et al. 2024, "Common diffusion noise schedules
    and sample steps are flawed", Table 2)."""
    if isinstance(section_counts, str):
        if section_counts.startswith("trailing"):
            desired_count = int(section_counts[len("trailing"):])
            if not 1 <= desired_count <= num_timesteps:
                raise ValueError(f"cannot create {desired_count} trailing steps out of {num_timesteps}")
            return {round(num_timesteps - i * num_timesteps / desired_count) - 1 for i in range(desired_count)}
        if section_counts.startswith("ddim"):
            desired_count = int(section_counts[len("ddim"):])
            for stride in range(1, num_timesteps):
                if len(range(0, num_timesteps, stride)) == desired_count:
                    return set(range(0, num_timesteps, stride))
            raise ValueError(f"cannot create exactly {desired_count} steps with an integer stride")
        section_counts = [int(x) for x in section_counts.split(",")]
    size_per = num_timesteps // len(section_counts)
    extra = num_timesteps % len(section_counts)
    start_idx, all_steps = 0, []
    for i, section_count in enumerate(section_counts):
        size = size_per + (1 if i < extra else 0)
        if size < section_count:
            raise ValueError(f"cannot divide section of {size} steps into {section_count}")
        frac_stride = 1 if section_count <= 1 else (size - 1) / (section_count - 1)
        cur_idx = 0.0
        for _ in range(section_count):
            all_steps.append(start_idx + round(cur_idx))
            cur_idx += frac_stride
        start_idx += size
    return set(all_steps)


class SpacedDiffusion(GaussianDiffusion):
    """A diffusion over a subset of the base steps; the model still sees original step indices."""

    def __init__(self, use_timesteps, **kwargs):
        self.use_timesteps = set(use_timesteps)
        base_diffusion = GaussianDiffusion(**kwargs)
        self.original_num_steps = len(kwargs["betas"])
        last_alpha_cumprod, new_betas, self.timestep_map = 1.0, [], []
        for i, alpha_cumprod in enumerate(base_diffusion.alphas_cumprod):
            if i in self.use_timesteps:
                new_betas.append(1 - alpha_cumprod / last_alpha_cumprod)
                last_alpha_cumprod = alpha_cumprod
                self.timestep_map.append(i)
        kwargs["betas"] = np.array(new_betas)
        super().__init__(**kwargs)

    def p_mean_variance(self, model, *args, **kwargs):
        return super().p_mean_variance(self._wrap_model(model), *args, **kwargs)

    def training_losses(self, model, *args, **kwargs):
        return super().training_losses(self._wrap_model(model), *args, **kwargs)

    def _wrap_model(self, model):
        if isinstance(model, _WrappedModel):
            return model
        return _WrappedModel(model, self.timestep_map)


class _WrappedModel:
    """Maps spaced step indices back to the original ones before calling the model."""

    def __init__(self, model, timestep_map):
        self.model = model
        self.timestep_map = timestep_map

    def __call__(self, x, ts, **kwargs):
        map_tensor = torch.tensor(self.timestep_map, device=ts.device, dtype=ts.dtype)
        return self.model(x, map_tensor[ts], **kwargs)
