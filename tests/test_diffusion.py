"""Diffusion against the official (DiT) code, for 1000, 250 and ddim10 respacing."""
import pytest
import torch

from nwm.diffusion import Sampler, create_diffusion, space_timesteps


def _rel(a, b):
    return ((a - b).norm() / b.norm().clamp(min=1e-30)).item()


@pytest.fixture(scope="module")
def ref(vectors_dir):
    return torch.load(vectors_dir / "diffusion_vectors.pt", weights_only=True)


@pytest.mark.parametrize("respacing", ["1000", "250", "ddim10"])
def test_reproduces_reference_vectors(ref, respacing):
    g = lambda k: ref[f"{respacing}/{k}"]
    diffusion = create_diffusion("" if respacing == "1000" else respacing)
    assert _rel(torch.from_numpy(diffusion.betas), g("betas")) <= 1e-5
    assert diffusion.timestep_map == g("timestep_map").tolist()
    model = lambda x, t: g("model_output")  # the recorded output of a random CDiT
    x_t = diffusion.q_sample(g("x_start"), g("t"), g("noise"))
    assert _rel(x_t, g("q_sample")) <= 1e-5
    out = diffusion.p_mean_variance(model, x_t, g("t"), clip_denoised=False)
    for key in ("mean", "variance", "log_variance", "pred_xstart"):
        assert _rel(out[key], g(f"p_mean_variance/{key}")) <= 1e-5, key
    losses = diffusion.training_losses(model, g("x_start"), g("t"), noise=g("noise"))
    for key in ("vb", "mse", "loss"):
        assert _rel(losses[key], g(f"training_losses/{key}")) <= 1e-5, key
    sample = diffusion.p_sample(model, x_t, g("t"), clip_denoised=False, noise=g("p_sample/torch_seed3_noise"))
    assert _rel(sample["sample"], g("p_sample/sample")) <= 1e-5
    ddim = diffusion.ddim_sample(model, x_t, g("t"), clip_denoised=False, eta=0.0)
    assert _rel(ddim["sample"], g("ddim_sample_eta0/sample")) <= 1e-5


def test_respacing_rules():
    assert space_timesteps(1000, "ddim10") == set(range(0, 1000, 100))
    steps = sorted(space_timesteps(1000, "250"))
    assert len(steps) == 250 and steps[0] == 0 and steps[-1] == 999
    assert len(space_timesteps(1000, "10,20")) == 30
    with pytest.raises(ValueError):
        space_timesteps(1000, "ddim999")  # no integer stride gives exactly 999 steps


def test_model_sees_original_step_indices():
    seen = []

    def model(x, t):
        seen.append(t.tolist())
        return torch.zeros(x.shape[0], 8, *x.shape[2:])
    Sampler("ddim", 10).sample(model, torch.zeros(1, 4, 2, 2))
    assert [s[0] for s in seen] == list(range(900, -1, -100))
    seen.clear()
    Sampler("ddim", 2, timestep_spacing="trailing").sample(model, torch.zeros(1, 4, 2, 2))
    assert [s[0] for s in seen] == [999, 499]


def test_velocity_prediction_is_consistent():
    """With predict_v, a model that outputs the true v recovers x_0 exactly."""
    diffusion = create_diffusion("", predict_v=True)
    x0, eps = torch.randn(3, 4, 2, 2), torch.randn(3, 4, 2, 2)
    t = torch.tensor([10, 500, 990])
    x_t = diffusion.q_sample(x0, t, eps)
    a = torch.from_numpy(diffusion.sqrt_alphas_cumprod)[t].float().view(-1, 1, 1, 1)
    s = torch.from_numpy(diffusion.sqrt_one_minus_alphas_cumprod)[t].float().view(-1, 1, 1, 1)
    v = a * eps - s * x0
    model = lambda x, tt: torch.cat([v, torch.zeros_like(v)], 1)
    out = diffusion.p_mean_variance(model, x_t, t, clip_denoised=False)
    torch.testing.assert_close(out["pred_xstart"], x0, atol=1e-4, rtol=1e-4)
    assert diffusion.training_losses(model, x0, t, noise=eps)["mse"].abs().max() < 1e-8


def test_sampler_interface_is_deterministic_and_validates():
    model = lambda x, t: torch.cat([0.1 * x, torch.zeros_like(x)], 1)
    for kind, steps in (("ddpm", 5), ("ddim", 10), ("ddim", 7)):
        sampler = Sampler(kind, steps)
        a = sampler.sample(model, torch.ones(2, 4, 2, 2), lambda: torch.full((2, 4, 2, 2), 0.5))
        b = sampler.sample(model, torch.ones(2, 4, 2, 2), lambda: torch.full((2, 4, 2, 2), 0.5))
        torch.testing.assert_close(a, b)
        assert sampler.diffusion.num_timesteps == steps
    with pytest.raises(ValueError):
        Sampler("euler", 10)
    with pytest.raises(ValueError):
        Sampler("ddim", 0)


def test_trailing_spacing_strides_down_from_the_last_training_step():
    assert space_timesteps(1000, "trailing2") == {999, 499}
    assert space_timesteps(1000, "trailing4") == {999, 749, 499, 249}
    assert space_timesteps(1000, "trailing1000") == set(range(1000))
    assert space_timesteps(1000, "ddim2") == {0, 500}  # the official (leading) respacing, for contrast
    with pytest.raises(ValueError):
        space_timesteps(1000, "trailing0")
    for spacing, visited in (("leading", [500, 0]), ("trailing", [999, 499])):
        seen = []

        def model(x, t):
            seen.append(int(t[0]))
            return torch.cat([0.1 * x, torch.zeros_like(x)], 1)

        Sampler("ddim", 2, timestep_spacing=spacing).sample(model, torch.ones(1, 4, 2, 2))
        assert seen == visited  # the model sees original step indices, the first one where sampling starts
    with pytest.raises(ValueError):
        Sampler("ddim", 2, timestep_spacing="linspace")


def test_one_trailing_step_is_the_models_x0_prediction():
    """From pure noise at step 999, one step returns the v-prediction's x_0 = sqrt(ab) x - sqrt(1 - ab) v,
    for DDIM and DDPM alike (the last step draws no noise); one leading step (t = 0 only) is refused."""
    v = torch.randn(2, 4, 2, 2)
    model = lambda x, t: torch.cat([v, torch.zeros_like(v)], 1)
    x_T = torch.randn(2, 4, 2, 2)
    for kind in ("ddim", "ddpm"):
        sampler = Sampler(kind, 1, timestep_spacing="trailing", diffusion_kwargs=(("predict_v", True),))
        alpha_bar = float(sampler.diffusion.alphas_cumprod[0])
        assert sampler.diffusion.timestep_map == [999]
        torch.testing.assert_close(sampler.sample(model, x_T),
                                   alpha_bar ** 0.5 * x_T - (1 - alpha_bar) ** 0.5 * v)
    with pytest.raises(ValueError, match="leading"):
        Sampler("ddim", 1, timestep_spacing="leading")
