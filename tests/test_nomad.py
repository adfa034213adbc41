"""NoMaD: the official layout key for key, strict loading, the DDPM schedule, tiny-preset sampling and training.
(The CLI training run, `nwm train policy`, is tested in test_navigation_eval.py.)"""
import numpy as np
import pytest
import torch

from nwm.checkpoints import CheckpointError, save_checkpoint
from nwm.data.trajectory_folder import write_trajectory
from nwm.models.nomad import DDPMSchedule, NoMaD
from nwm.planning.policy import (NoMaDSampler, deltas_to_waypoints, load_nomad, load_nomad_state_dict, sample_waypoints,
                                 waypoints_to_deltas)
from nwm.train.policy import NoMaDDataset

# docs/reference.md, NoMaD noise schedule (diffusers squaredcos_cap_v2, K = 10)
REFERENCE_BETAS = [0.0279, 0.0755, 0.1244, 0.1772, 0.2373, 0.3099, 0.4040, 0.5370, 0.7438, 0.9990]


def reference_keys(vectors_dir):
    lines = (vectors_dir / "nomad_state_dict_keys.txt").read_text().splitlines()
    return [(k, tuple(int(d) for d in s.strip("()").split(",") if d.strip())) for k, s in (l.split("\t") for l in lines)]


@pytest.fixture(scope="module")
def official(vectors_dir):
    torch.manual_seed(0)
    return NoMaD("official").eval()


@pytest.fixture(scope="module")
def synthetic(vectors_dir):
    g = torch.Generator().manual_seed(1)
    return {k: torch.randn(shape, generator=g) for k, shape in reference_keys(vectors_dir)}


def test_official_layout_matches_the_reference_key_for_key(vectors_dir):
    with torch.device("meta"):
        model = NoMaD("official")
    ours = [(k, tuple(v.shape)) for k, v in model.state_dict().items()]
    assert ours == reference_keys(vectors_dir)  # same keys, shapes and order (645 entries)
    assert sum(p.numel() for p in model.parameters()) == 19_049_675  # docs/reference.md, NoMaD architecture


def test_official_loads_strictly_also_with_module_prefix(official, synthetic):
    load_nomad_state_dict(official, synthetic)
    key = "noise_pred_net.final_conv.1.weight"
    assert torch.equal(official.state_dict()[key], synthetic[key])
    prefixed = {f"module.{k}": v + 1 for k, v in synthetic.items()}
    load_nomad_state_dict(official, prefixed)
    assert torch.equal(official.state_dict()[key], synthetic[key] + 1)
    unused = {k: v for k, v in synthetic.items() if "._fc." not in k and ".sa_layer." not in k}
    load_nomad_state_dict(official, unused)  # the never-used keys may be absent


def test_mismatched_state_dict_fails_loudly_naming_the_keys(official, synthetic):
    bad = dict(synthetic)
    del bad["vision_encoder.compress_obs_enc.weight"]
    bad["vision_encoder.extra.weight"] = torch.zeros(1)
    bad["dist_pred_net.network.0.weight"] = torch.zeros(64, 128)
    with pytest.raises(CheckpointError) as err:
        load_nomad_state_dict(official, bad)
    text = str(err.value)
    for key in ("compress_obs_enc.weight", "vision_encoder.extra.weight", "dist_pred_net.network.0.weight"):
        assert key in text
    assert "missing" in text and "unexpected" in text and "wrong shape" in text


def test_official_plain_file_loads_from_disk(official, synthetic, tmp_path):
    path = tmp_path / "nomad.pth"
    torch.save(synthetic, path)
    model = load_nomad(path)
    assert model.config["preset"] == "official"
    key = "vision_encoder.sa_encoder.layers.3.linear2.weight"
    assert torch.equal(model.state_dict()[key], synthetic[key])


def test_official_forward_shapes_and_goal_masking(official):
    ctx = torch.rand(1, 4, 3, 64, 64) * 2 - 1  # resized to 96 inside
    goal_a, goal_b = torch.rand(2, 1, 3, 64, 64) * 2 - 1
    masked = torch.ones(1, dtype=torch.long)
    with torch.no_grad():
        a, b = official.encode(ctx, goal_a, masked), official.encode(ctx, goal_b, masked)
        assert a.shape == (1, 256) and torch.equal(a, b)  # a masked goal is never seen
        assert not torch.equal(official.encode(ctx, goal_a), official.encode(ctx, goal_b))
    assert official.distance(ctx, goal_a).shape == (1,)


def test_ddpm_schedule_matches_the_reference_betas():
    schedule = DDPMSchedule(10)
    assert schedule.betas.tolist() == pytest.approx(REFERENCE_BETAS, abs=1e-4)
    x = torch.randn(3, 8, 2)
    out = schedule.step(torch.zeros_like(x), 0, x * 10)
    assert out.abs().max() <= 1  # the last step returns the clipped x0


def test_waypoint_units_round_trip():
    deltas = torch.rand(4, 8, 2) * 2 - 1
    torch.testing.assert_close(waypoints_to_deltas(deltas_to_waypoints(deltas)), deltas, atol=1e-5, rtol=0)
    zero = deltas_to_waypoints(torch.zeros(1, 2, 2))  # normalised 0 = (1.25, 0) units per step
    torch.testing.assert_close(zero, torch.tensor([[[1.25, 0.0], [2.5, 0.0]]]))


def test_tiny_samples_have_the_right_shape_and_are_deterministic():
    torch.manual_seed(0)
    model = NoMaD("tiny").eval()
    ctx, goal = torch.rand(2, 4, 3, 64, 64) * 2 - 1, torch.rand(2, 3, 64, 64) * 2 - 1
    a = sample_waypoints(model, ctx, goal, 3, torch.Generator().manual_seed(4))
    b = sample_waypoints(model, ctx, goal, 3, torch.Generator().manual_seed(4))
    c = sample_waypoints(model, ctx, None, 3, torch.Generator().manual_seed(5))
    assert a.shape == (2, 3, 8, 2) and c.shape == (2, 3, 8, 2)
    assert torch.equal(a, b) and not torch.equal(a, c)
    steps = torch.diff(a, dim=-2, prepend=torch.zeros_like(a[..., :1, :]))  # within the action_stats box
    assert (steps[..., 0] >= -2.5 - 1e-4).all() and (steps[..., 0] <= 5 + 1e-4).all() and steps[..., 1].abs().max() <= 4 + 1e-4
    policy = NoMaDSampler(model, ctx[:1], None, spacing=0.25)
    metric = policy(5, torch.Generator().manual_seed(0))
    assert metric.shape == (5, 8, 2)
    with pytest.raises(ValueError, match="context frames"):
        model.sample_deltas(ctx[:, :2])


def test_a_sample_is_the_function_of_its_noises_cem_searches():
    torch.manual_seed(0)
    model = NoMaD("tiny").eval()
    ctx, goal = torch.rand(1, 4, 3, 64, 64) * 2 - 1, torch.rand(1, 3, 64, 64) * 2 - 1
    policy = NoMaDSampler(model, ctx, goal, spacing=0.25)
    k, t, _ = model.noise_shape
    assert (k, t) == (10, 8) and policy.noise_dim == 160
    g = torch.Generator().manual_seed(3)  # the draws sample_deltas makes, in its order: x_T, then each step's
    noise = torch.stack([torch.randn(5, t, 2, generator=g) for _ in range(k)], 1)
    torch.testing.assert_close(policy.from_noise(noise.reshape(5, -1)), policy(5, torch.Generator().manual_seed(3)))
    moved = policy.from_noise(noise.reshape(5, -1) + 0.5)
    assert not torch.allclose(moved, policy(5, torch.Generator().manual_seed(3)))
    with pytest.raises(ValueError, match="noise must be"):
        model.sample_deltas(ctx, goal, 5, noise=noise[:, :3])


def _tiny_split(tmp_path):
    from nwm.data.datasets import TrajectorySplit
    rng = np.random.default_rng(0)
    for name in ("a", "b"):
        t = 30
        poses = np.stack([np.arange(t) * 0.25, np.zeros(t), np.linspace(0, 0.5, t)], 1)
        write_trajectory(tmp_path, name, rng.integers(0, 255, (t, 64, 64, 3), dtype=np.uint8), poses)
    return TrajectorySplit(tmp_path, ["a", "b"], 0.25, image_size=64, transform="resize", preload=True, progress=False)


def test_dataset_items_and_loading_a_checkpoint(tmp_path):
    split = _tiny_split(tmp_path / "data")
    data = NoMaDDataset(split)
    item = data[0]
    assert item["context"].shape == (4, 3, 64, 64) and item["actions"].shape == (8, 2)
    assert torch.equal(data[0]["actions"], item["actions"])  # seeded offsets
    torch.manual_seed(0)
    model = NoMaD("tiny")
    config = {**model.config, "down_dims": list(model.config["down_dims"]), "conv_channels":
              list(model.config["conv_channels"]), "metric_waypoint_spacing": 0.25, "train_config": {"x": 1}}
    save_checkpoint(tmp_path / "nomad.pt", model=model.state_dict(), ema=model.state_dict(), config=config)
    loaded = load_nomad(tmp_path / "nomad.pt")  # extra config keys (spacing, train config) are ignored
    assert loaded.config["preset"] == "tiny" and not loaded.training
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in loaded.state_dict().items())
    save_checkpoint(tmp_path / "wrong.pt", model={"x": torch.zeros(1)}, config={"preset": "tiny"})
    with pytest.raises(CheckpointError, match="missing"):
        load_nomad(tmp_path / "wrong.pt")
