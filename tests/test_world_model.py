"""The facade: rollouts batch, are deterministic under a seed, time skip composes actions."""
import pytest
import torch

from nwm.models.autoencoder import TinyAutoencoder
from nwm.models.cdit import CDiT_models
from nwm.world_model import WorldModel


@pytest.fixture(scope="module")
def wm():
    torch.manual_seed(0)
    cdit = CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16)
    for block in cdit.blocks:  # a random model whose output depends on its inputs
        torch.nn.init.normal_(block.adaLN_modulation[-1].weight, std=0.02)
    torch.nn.init.normal_(cdit.final_layer.linear.weight, std=0.02)
    return WorldModel(cdit, TinyAutoencoder(64), device="cpu")


def test_eight_step_rollout_batched_and_deterministic(wm):
    ctx = torch.randn(3, 4, 4, 16, 16)
    steps = torch.tensor([[0.25, 0.0, 0.1]]).repeat(3, 8, 1)
    steps[1, :, 2] = -0.2
    sampler = wm.sampler("ddim", 5)
    a = wm.rollout(ctx, steps, sampler, seed=7)
    b = wm.rollout(ctx, steps, sampler, seed=7)
    assert a.latents.shape == (3, 8, 4, 16, 16)
    torch.testing.assert_close(a.latents, b.latents, rtol=0, atol=0)
    first_two = wm.rollout(ctx[:2], steps[:2], sampler, seed=7)  # a candidate ignores the rest of the batch
    torch.testing.assert_close(first_two.latents, a.latents[:2], rtol=1e-5, atol=1e-5)
    c = wm.rollout(ctx, steps, sampler, seed=8)
    assert (a.latents - c.latents).abs().max() > 1e-4  # another seed, other frames
    frames = a.frames(wm)
    assert frames.shape == (3, 8, 3, 64, 64) and frames.abs().max() <= 1


def test_ddpm_rollout_with_decode_feedback_is_deterministic(wm):
    ctx = torch.randn(2, 4, 4, 16, 16)
    steps = torch.tensor([[0.2, 0.05, 0.0]]).repeat(2, 4, 1)
    sampler = wm.sampler("ddpm", 4)
    a = wm.rollout(ctx, steps, sampler, seed=1, feedback="decode")
    b = wm.rollout(ctx, steps, sampler, seed=1, feedback="decode")
    torch.testing.assert_close(a.latents, b.latents, rtol=0, atol=0)
    with pytest.raises(ValueError):
        wm.rollout(ctx, steps, sampler, feedback="pixels")


def test_time_skip_composes_steps_and_poses(wm):
    ctx = torch.randn(1, 4, 4, 16, 16)
    steps = torch.tensor([[[0.25, 0.0, 0.3]] * 8])
    plain = wm.rollout(ctx, steps, wm.sampler("ddim", 2))
    skipped = wm.rollout(ctx, steps, wm.sampler("ddim", 2), time_skip=2)
    assert skipped.latents.shape[1] == 4
    torch.testing.assert_close(skipped.poses[:, -1], plain.poses[:, -1], atol=1e-5, rtol=1e-5)


def test_block_rollout_predicts_each_block_one_shot_from_one_window_then_feeds_it_back(wm):
    from nwm.data import actions as A
    ctx = torch.randn(2, 4, 4, 16, 16)
    steps = torch.tensor([[0.25, 0.05, 0.2]]).repeat(2, 8, 1)
    steps[1, :, 2] = -0.3
    sampler = wm.sampler("ddim", 2)
    out = wm.rollout(ctx, steps, sampler, seed=5, block=4)
    assert out.latents.shape == (2, 8, 4, 16, 16)
    torch.testing.assert_close(out.poses, wm.rollout(ctx, steps, sampler, block=1).poses)
    # Replay by hand: two hops, each four one-shot predictions at k = 1..4 from one window, the noise
    # drawn in turn from each candidate's generator.
    gens = wm._generators(5, 2)
    block_gens = [g for g in gens for _ in range(4)]
    window, k = ctx, torch.tensor([1, 2, 3, 4]).repeat(2)
    for hop in (0, 4):
        deltas = A.integrate(torch.zeros(2, 3), steps[:, hop:hop + 4]).flatten(0, 1)
        z = wm.predict(window.repeat_interleave(4, 0), deltas, k, sampler, generators=block_gens).unflatten(0, (2, 4))
        torch.testing.assert_close(out.latents[:, hop:hop + 4], z, rtol=1e-5, atol=1e-5)
        window = z  # four predictions fill the whole four-frame window
    # A candidate ignores the rest of the batch.
    torch.testing.assert_close(wm.rollout(ctx[:1], steps[:1], sampler, seed=5, block=4).latents, out.latents[:1],
                               rtol=1e-5, atol=1e-5)
    assert (out.latents - wm.rollout(ctx, steps, sampler, seed=5, block=1).latents).abs().max() > 1e-4
    with pytest.raises(ValueError, match="block 3 must divide"):
        wm.rollout(ctx, steps, sampler, block=3)


def test_context_noise_rollout_noises_each_fed_back_frame_and_marks_it_for_the_model(wm):
    torch.manual_seed(1)
    cdit = CDiT_models["CDiT-Ti/2"](context_size=4, input_size=16, context_noise_embedding=True)
    cdit.load_state_dict(wm.cdit.state_dict(), strict=False)
    torch.nn.init.normal_(cdit.context_noise_embedder.mlp[2].weight, std=0.05)  # levels change the output
    leveled = WorldModel(cdit, wm.autoencoder, device="cpu", rollout_context_noise=0.2)
    ctx = torch.randn(2, 4, 4, 16, 16)
    steps = torch.tensor([[0.25, 0.0, 0.1]]).repeat(2, 3, 1)
    sampler = wm.sampler("ddim", 2)
    seen = []
    embed = cdit.embed_context
    cdit.embed_context = lambda x_cond, context_noise=None: seen.append((x_cond, context_noise)) or embed(
        x_cond, context_noise)
    out = leveled.rollout(ctx, steps, sampler, seed=3)  # the model's default level
    cdit.embed_context = embed
    levels = torch.stack([noise for _, noise in seen])  # (hop, N, ctx)
    expected = torch.tensor([[0.0] * 4, [0.0] * 3 + [0.2], [0.0] * 2 + [0.2] * 2])[:, None].expand(3, 2, 4)
    torch.testing.assert_close(levels, expected)  # true frames clean, the model's own frames marked
    # Replay: each fed-back frame is the prediction plus std-0.2 noise drawn from the candidate's generator.
    gens = leveled._generators(3, 2)
    window = ctx
    for i in range(3):
        torch.testing.assert_close(seen[i][0], window)
        z = leveled.predict(window, steps[:, i], 1, sampler, generators=gens, context_noise=seen[i][1])
        torch.testing.assert_close(out.latents[:, i], z, rtol=1e-5, atol=1e-5)
        window = torch.cat([window, z[:, None] + 0.2 * leveled._noise(gens, z.shape[1:], "cpu")[:, None]], 1)[:, 1:]
    clean = leveled.rollout(ctx, steps, sampler, seed=3, context_noise=0.0)
    assert (out.context_noise, clean.context_noise) == (0.2, 0.0)  # the rollout says which std it used
    torch.testing.assert_close(clean.latents[:, 0], out.latents[:, 0])  # the first prediction sees true frames
    assert (clean.latents[:, 1:] - out.latents[:, 1:]).abs().max() > 1e-3
    with pytest.raises(ValueError, match="context-noise levels"):
        wm.rollout(ctx, steps, sampler, context_noise=0.1)  # a model not trained for it


def test_auto_precision_follows_measurement(wm, monkeypatch):
    from nwm import precision
    assert not wm.uses_bf16(64)  # the default is fp32 everywhere
    timed = []
    monkeypatch.setattr(precision, "speedup", lambda fn, device, repeats=3: timed.append(fn) or model_speedup)
    # A CPU that emulates bf16 (the op-level probe 46x slower): fp32 at every batch, no model is timed.
    monkeypatch.setattr(precision, "probe", lambda device: precision.Bf16Probe("cpu", 0.02, 0.03))
    model_speedup = 2.0
    slow_cpu = WorldModel(wm.cdit, wm.autoencoder, device="cpu", precision="auto")
    assert not any(slow_cpu.uses_bf16(n) for n in (1, 16, 120)) and not timed
    # A CPU with native bf16: one forward timed per batch bucket, bf16 only where it measured faster.
    monkeypatch.setattr(precision, "probe", lambda device: precision.Bf16Probe("cpu", 1.6, 1.5))
    fast_cpu = WorldModel(wm.cdit, wm.autoencoder, device="cpu", precision="auto")
    assert fast_cpu.uses_bf16(16) and fast_cpu.uses_bf16(9) and fast_cpu.uses_bf16(120)
    assert len(timed) == 1  # 9, 16 and 120 share the last bucket
    model_speedup = 0.9
    assert not fast_cpu.uses_bf16(1) and len(timed) == 2
    assert fast_cpu.precision_choices()["bf16_by_batch_bucket"] == {"1": False, "16": True}
    timed[0]()  # what was timed is a real denoiser forward at that batch
    with pytest.raises(ValueError, match="precision"):
        WorldModel(wm.cdit, wm.autoencoder, device="cpu", precision="fp16")


def test_precision_probe_and_training_setting():
    from nwm import precision
    result = precision.probe("cpu")
    assert result.gemm_speedup > 0 and result.conv_speedup > 0
    assert precision.resolve_bf16("auto", "cpu")[0] == result.pays
    assert precision.resolve_bf16(False, "cpu") == (False, "bf16: false in the config")
    with pytest.raises(ValueError, match="auto"):
        precision.resolve_bf16("yes", "cpu")
    assert precision.cpu_info().model and "cpu" in precision.machine_json()


def test_bf16_prediction_stays_near_fp32(wm):
    ctx, deltas = torch.randn(8, 4, 4, 16, 16), torch.tensor([[0.5, 0.1, 0.2]]).repeat(8, 1)
    bf16 = WorldModel(wm.cdit, wm.autoencoder, device="cpu", precision="bf16")
    sampler = wm.sampler("ddim", 4)
    ref, low = wm.predict(ctx, deltas, 4, sampler, seed=3), bf16.predict(ctx, deltas, 4, sampler, seed=3)
    assert low.dtype == torch.float32
    rel = (low - ref).norm() / ref.norm()
    assert 0 < rel < 0.05, rel  # bf16 changes the numbers a little, never the picture


def test_warm_up_reports_each_batch_size_as_it_finishes(wm):
    told = []
    seconds = wm.warm_up((1, 3), wm.sampler("ddim", 2), on_batch=lambda n, s: told.append((n, s)))
    assert told == list(seconds.items()) and [n for n, _ in told] == [1, 3]


@pytest.mark.slow
def test_warmed_only_runs_other_batch_sizes_eager(wm):
    from torch._dynamo.utils import counters
    fast = WorldModel(wm.cdit, wm.autoencoder, device="cpu", compile=True)
    fast.warm_up((2,), wm.sampler("ddim", 2), only=True)
    graphs = counters["stats"]["unique_graphs"]
    ctx, deltas = torch.randn(3, 4, 4, 16, 16), torch.tensor([[0.25, 0.0, 0.0]]).repeat(3, 1)
    sampler = wm.sampler("ddim", 2)
    torch.testing.assert_close(fast.decode(fast.predict(ctx, deltas, 2, sampler, seed=1)),
                               wm.decode(wm.predict(ctx, deltas, 2, sampler, seed=1)))
    assert counters["stats"]["unique_graphs"] == graphs   # batch 3 built no graph
    fast.decode(fast.predict(ctx[:2], deltas[:2], 2, sampler, seed=1))
    assert counters["stats"]["unique_graphs"] == graphs   # batch 2 reused its own


@pytest.mark.slow
def test_compiled_denoiser_matches_eager_and_warms_up(wm):
    fast = WorldModel(wm.cdit, wm.autoencoder, device="cpu", compile=True)
    seconds = fast.warm_up((2,), wm.sampler("ddim", 2))
    assert set(seconds) == {2} and seconds[2] > 0
    ctx, deltas = torch.randn(2, 4, 4, 16, 16), torch.tensor([[0.25, 0.0, 0.0], [0.5, 0.2, -0.3]])
    sampler = wm.sampler("ddim", 3)
    torch.testing.assert_close(fast.predict(ctx, deltas, 2, sampler, seed=1),
                               wm.predict(ctx, deltas, 2, sampler, seed=1), rtol=1e-3, atol=1e-4)


def test_sampler_takes_the_models_default_timestep_spacing_unless_told(wm):
    assert wm.sampler().timestep_spacing == "leading"  # an epsilon model keeps the official spacing
    v_model = WorldModel(wm.cdit, wm.autoencoder, device="cpu", diffusion_kwargs={"predict_v": True})
    assert v_model.sampler().timestep_spacing == "trailing"
    assert v_model.sampler("ddim", 4, timestep_spacing="leading").diffusion.timestep_map == [0, 250, 500, 750]
    assert v_model.sampler("ddim", 4).diffusion.timestep_map == [249, 499, 749, 999]


def test_sd_vae_adapter_samples_reproducibly_and_rebuilds_from_its_config(tmp_path, monkeypatch):
    """The official SD-VAE through a stand-in diffusers module (no weights here): the posterior sample is
    seeded, so the same frames encode alike; its config names its folder, so a checkpoint can rebuild it."""
    import sys
    import types

    from nwm.models.autoencoder import SD_VAE_SCALE, SDVAE, build_autoencoder

    class Posterior:
        def __init__(self, mean):
            self.mean = mean

        def sample(self, generator=None):
            return self.mean + torch.randn(self.mean.shape, generator=generator)

    class FakeKL(torch.nn.Module):
        @classmethod
        def from_pretrained(cls, path, local_files_only, **options):
            assert local_files_only and options == {"low_cpu_mem_usage": False}   # nothing fetched, no accelerate
            return cls()

        def encode(self, images):
            return types.SimpleNamespace(latent_dist=Posterior(images[:, :, ::8, ::8].mean(1, keepdim=True).repeat(1, 4, 1, 1)))

    models = types.ModuleType("diffusers.models")
    models.AutoencoderKL = FakeKL
    monkeypatch.setitem(sys.modules, "diffusers", types.ModuleType("diffusers"))
    monkeypatch.setitem(sys.modules, "diffusers.models", models)
    (tmp_path / "config.json").write_text("{}")
    vae = SDVAE(tmp_path)
    images = torch.rand(2, 3, 16, 16) * 2 - 1
    first, again = vae.encode(images), vae.encode(images)
    torch.testing.assert_close(first, again, rtol=0, atol=0)  # one sample, every time
    mean = SDVAE(tmp_path, sample_posterior=False).encode(images)
    assert not torch.allclose(first, mean) and mean.shape == (2, 4, 2, 2)
    other = vae.encode(images, generator=torch.Generator().manual_seed(5))
    assert not torch.allclose(first, other)
    torch.testing.assert_close(mean, images[:, :, ::8, ::8].mean(1, keepdim=True).repeat(1, 4, 1, 1) * SD_VAE_SCALE)
    rebuilt = build_autoencoder(vae.config())
    assert isinstance(rebuilt, SDVAE) and rebuilt.path == str(tmp_path) and rebuilt.sample_posterior
