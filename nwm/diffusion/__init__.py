"""DiT-style Gaussian diffusion (docs/reference.md, Diffusion) and a small sampler interface on top."""
from . import gaussian_diffusion as gd
from .respace import SpacedDiffusion, space_timesteps
from .sampler import SAMPLERS, TIMESTEP_SPACINGS, Sampler

# The default sampler everywhere (CLI, server, planners, eval), chosen by measurement on the shipped model:
# the cheapest setting of bench/bench_frontier.py within 0.5 dB PSNR and 5 points of pose retrieval of the
# best (docs/results/frontier.json). The official protocol is ("ddpm", 250) with the leading timestep spacing.
DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS = "ddim", 2  # with the trailing spacing (frontier.json, "chosen")


def default_timestep_spacing(predict_v: bool) -> str:
    """Trailing for a v-prediction model (measured on the shipped one, docs/results/frontier.json: DDIM 2
    trailing beats leading by about 1 dB at k = 4, at the same cost). An
    epsilon model keeps the official leading spacing: its first x0 estimate at step 999 divides the
    predicted noise's error by sqrt(alpha_bar_999) = 0.006."""
    return "trailing" if predict_v else "leading"


def model_sampler(diffusion_kwargs: dict, kind: str = DEFAULT_SAMPLER_KIND, steps: int = DEFAULT_SAMPLER_STEPS,
                  eta: float = 0.0, timestep_spacing: str | None = None) -> Sampler:
    """A sampler that reads a model's output as it was trained (``diffusion_kwargs``: its training-time
    ``create_diffusion`` settings); ``timestep_spacing`` None takes that model's default."""
    spacing = timestep_spacing or default_timestep_spacing(bool(diffusion_kwargs.get("predict_v", False)))
    return Sampler(kind, steps, eta, spacing, tuple(sorted(diffusion_kwargs.items())))


def create_diffusion(timestep_respacing, noise_schedule="linear", use_kl=False, sigma_small=False,
                     predict_xstart=False, learn_sigma=True, rescale_learned_sigmas=False,
                     diffusion_steps=1000, predict_v=False):
    """DiT's factory with its defaults (the official NWM setting). ``predict_v`` is a departure."""
    betas = gd.get_named_beta_schedule(noise_schedule, diffusion_steps)
    if use_kl:
        loss_type = gd.LossType.RESCALED_KL
    elif rescale_learned_sigmas:
        loss_type = gd.LossType.RESCALED_MSE
    else:
        loss_type = gd.LossType.MSE
    if timestep_respacing is None or timestep_respacing == "":
        timestep_respacing = [diffusion_steps]
    if predict_v:
        mean_type = gd.ModelMeanType.VELOCITY
    else:
        mean_type = gd.ModelMeanType.START_X if predict_xstart else gd.ModelMeanType.EPSILON
    if learn_sigma:
        var_type = gd.ModelVarType.LEARNED_RANGE
    else:
        var_type = gd.ModelVarType.FIXED_SMALL if sigma_small else gd.ModelVarType.FIXED_LARGE
    return SpacedDiffusion(use_timesteps=space_timesteps(diffusion_steps, timestep_respacing), betas=betas,
                           model_mean_type=mean_type, model_var_type=var_type, loss_type=loss_type)


__all__ = ["create_diffusion", "default_timestep_spacing", "model_sampler", "space_timesteps", "SpacedDiffusion", "Sampler",
           "SAMPLERS", "TIMESTEP_SPACINGS", "gd"]
