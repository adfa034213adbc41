"""Metrics: PSNR/MSE/SSIM, LPIPS-Alex (random weights of the official layout), ATE/RPE/goal errors."""
import math

import numpy as np
import pytest
import torch

from nwm.checkpoints import CheckpointError
from nwm.data.transforms import images_to_tensor
from nwm.metrics import LPIPS, ate, lpips_available, mse, pos_diff_norm, psnr, rpe, ssim, yaw_diff_norm
from nwm.metrics.lpips import LPIPSWeightsMissing, build_lpips_weights
from nwm.metrics.trajectory import planning_metrics


def random_images(n, size, seed):
    rng = np.random.default_rng(seed)
    return images_to_tensor(rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8))


# ---------------------------------------------------------------- PSNR / MSE


def test_psnr_identical_is_inf():
    x = random_images(3, 16, 0)
    assert torch.isinf(psnr(x, x)).all() and (psnr(x, x) > 0).all()
    assert torch.equal(mse(x, x), torch.zeros(3))


def test_psnr_constant_offset_known_value():
    # An offset of 10 grey levels everywhere: PSNR = 20 log10(255 / 10) = 28.1308 dB.
    base = np.full((2, 16, 16, 3), 100, dtype=np.uint8)
    a, b = images_to_tensor(base), images_to_tensor(base + 10)
    assert torch.allclose(psnr(a, b), torch.full((2,), 20 * math.log10(25.5)), atol=1e-4)
    assert torch.allclose(mse(a, b), torch.full((2,), (20 / 255) ** 2), atol=1e-7)


def test_psnr_is_per_image():
    a = torch.zeros(2, 3, 8, 8)
    b = a.clone()
    b[1] += 0.2
    out = psnr(a, b)
    assert out.shape == (2,) and torch.isinf(out[0]) and torch.isclose(out[1], torch.tensor(10 * math.log10(4 / 0.04)))


def test_image_metrics_reject_mismatched_shapes():
    with pytest.raises(ValueError, match="same shape"):
        psnr(torch.zeros(2, 3, 8, 8), torch.zeros(2, 3, 8, 9))
    with pytest.raises(ValueError, match="at least 11x11"):
        ssim(torch.zeros(1, 3, 10, 10), torch.zeros(1, 3, 10, 10))


# ---------------------------------------------------------------- SSIM


def slow_ssim(x: np.ndarray, y: np.ndarray, data_range: float = 2.0) -> float:
    """Wang et al. SSIM by a direct loop over every 11x11 window that fits; (C, H, W) float64."""
    offsets = np.arange(11) - 5
    g = np.exp(-offsets ** 2 / (2 * 1.5 ** 2))
    w = np.outer(g, g) / np.outer(g, g).sum()
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    per_channel = []
    for xc, yc in zip(x, y):
        values = []
        for i in range(xc.shape[0] - 10):
            for j in range(xc.shape[1] - 10):
                px, py = xc[i:i + 11, j:j + 11], yc[i:i + 11, j:j + 11]
                mx, my = (w * px).sum(), (w * py).sum()
                vx, vy = (w * (px - mx) ** 2).sum(), (w * (py - my) ** 2).sum()
                cxy = (w * (px - mx) * (py - my)).sum()
                values.append((2 * mx * my + c1) * (2 * cxy + c2) / ((mx ** 2 + my ** 2 + c1) * (vx + vy + c2)))
        per_channel.append(np.mean(values))
    return float(np.mean(per_channel))


def test_ssim_identical_is_one_and_noise_lowers_it():
    x = random_images(2, 24, 1)
    assert torch.allclose(ssim(x, x), torch.ones(2), atol=1e-6)
    gen = torch.Generator().manual_seed(0)
    slight = (x + 0.05 * torch.randn(x.shape, generator=gen)).clamp(-1, 1)
    heavy = (x + 0.5 * torch.randn(x.shape, generator=gen)).clamp(-1, 1)
    s_slight, s_heavy = ssim(slight, x), ssim(heavy, x)
    assert (s_slight < 1).all() and (s_heavy < s_slight).all()


def test_ssim_matches_slow_reference():
    gen = torch.Generator().manual_seed(2)
    x = torch.rand(2, 3, 15, 17, generator=gen) * 2 - 1
    y = (0.6 * x + 0.4 * (torch.rand(x.shape, generator=gen) * 2 - 1)).clamp(-1, 1)
    fast = ssim(x, y)
    slow = [slow_ssim(x[i].double().numpy(), y[i].double().numpy()) for i in range(2)]
    assert np.allclose(fast.numpy(), slow, atol=1e-4), (fast, slow)


def test_ssim_matches_skimage():
    metrics = pytest.importorskip("skimage.metrics")
    x = random_images(2, 32, 3)
    y = (x + 0.3 * torch.randn(x.shape, generator=torch.Generator().manual_seed(3))).clamp(-1, 1)
    ours = ssim(x, y)
    for i in range(2):
        ref = metrics.structural_similarity(
            x[i].permute(1, 2, 0).double().numpy(), y[i].permute(1, 2, 0).double().numpy(), channel_axis=-1,
            gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=2.0)
        assert abs(float(ours[i]) - ref) < 1e-5


# ---------------------------------------------------------------- LPIPS

# What torchvision's alexnet().features and lpips' weights/v0.1/alex.pth hold (key -> shape).
OFFICIAL_LPIPS_ALEX_KEYS = {
    "features.0.weight": (64, 3, 11, 11), "features.0.bias": (64,),
    "features.3.weight": (192, 64, 5, 5), "features.3.bias": (192,),
    "features.6.weight": (384, 192, 3, 3), "features.6.bias": (384,),
    "features.8.weight": (256, 384, 3, 3), "features.8.bias": (256,),
    "features.10.weight": (256, 256, 3, 3), "features.10.bias": (256,),
    "lin0.model.1.weight": (1, 64, 1, 1), "lin1.model.1.weight": (1, 192, 1, 1),
    "lin2.model.1.weight": (1, 384, 1, 1), "lin3.model.1.weight": (1, 256, 1, 1),
    "lin4.model.1.weight": (1, 256, 1, 1),
}


def random_lpips_weights(seed=0):
    gen = torch.Generator().manual_seed(seed)
    weights = {k: torch.randn(shape, generator=gen) * 0.05 for k, shape in OFFICIAL_LPIPS_ALEX_KEYS.items()}
    for k in weights:
        if k.startswith("lin"):
            weights[k] = weights[k].abs()  # lpips clamps its linear weights to be non-negative
    return weights


@pytest.fixture(scope="module")
def lpips_net():
    return LPIPS(random_lpips_weights())


def test_lpips_layout_is_the_official_one(lpips_net):
    assert {k: tuple(v.shape) for k, v in lpips_net.state_dict().items()} == OFFICIAL_LPIPS_ALEX_KEYS


def test_lpips_distance_properties(lpips_net):
    x, y = random_images(3, 64, 4), random_images(3, 64, 5)
    with torch.no_grad():
        self_d, d_xy, d_yx = lpips_net(x, x), lpips_net(x, y), lpips_net(y, x)
        one_goal = lpips_net(x, y[:1])
    assert self_d.shape == (3,) and torch.equal(self_d, torch.zeros(3))
    assert torch.allclose(d_xy, d_yx) and (d_xy > 0).all()
    assert torch.allclose(one_goal, lpips_net(x, y[:1].expand(3, -1, -1, -1)))


def test_lpips_hand_computed_tiny_case():
    # conv0 copies the scaled red channel to feature 0 and the scaled green channel to feature 1 (kernel
    # centre taps); every later conv is zero, so only tap 0 contributes. A uniform image (r, g, b) then
    # has at every tap-0 position the vector relu((r + .030) / .458, (g + .088) / .448) (all 49
    # positions of a 32x32 input sample inside the image, so padding plays no part), unit-normalised;
    # d = sum_c w_c (u_c - v_c)^2 averaged over the (equal) positions.
    weights = {k: torch.zeros(shape) for k, shape in OFFICIAL_LPIPS_ALEX_KEYS.items()}
    weights["features.0.weight"][0, 0, 5, 5] = 1.0
    weights["features.0.weight"][1, 1, 5, 5] = 1.0
    weights["lin0.model.1.weight"][0, :2, 0, 0] = torch.tensor([0.7, 0.2])
    net = LPIPS(weights)

    def unit(r, g):
        a, b = max((r + 0.030) / 0.458, 0), max((g + 0.088) / 0.448, 0)
        return np.array([a, b]) / math.hypot(a, b)

    def uniform(r, g):
        return torch.tensor([r, g, 0.0]).view(1, 3, 1, 1).expand(1, 3, 32, 32)

    u, v = unit(0.5, 0.5), unit(0.2, 0.9)
    expected = 0.7 * (u[0] - v[0]) ** 2 + 0.2 * (u[1] - v[1]) ** 2
    with torch.no_grad():
        assert net(uniform(0.5, 0.5), uniform(0.2, 0.9)).item() == pytest.approx(expected, rel=1e-5)
        # Unit normalisation: (0.43, 0.288) scales to twice the feature vector of (0.2, 0.1): distance 0.
        assert net(uniform(0.2, 0.1), uniform(0.43, 0.288)).item() == pytest.approx(0, abs=1e-6)


def test_lpips_weights_file_round_trip(tmp_path):
    # Build our file from the two upstream-shaped files, then load it by path.
    weights = random_lpips_weights(1)
    alexnet = {k: v for k, v in weights.items() if k.startswith("features.")}
    alexnet["classifier.1.weight"] = torch.zeros(4096, 9216)  # torchvision's file also has the classifier
    torch.save(alexnet, tmp_path / "alexnet-owt.pth")
    torch.save({k: v for k, v in weights.items() if k.startswith("lin")}, tmp_path / "alex.pth")
    out = build_lpips_weights(tmp_path / "alexnet-owt.pth", tmp_path / "alex.pth", tmp_path / "lpips" / "w.pt")
    assert lpips_available(out)
    x, y = random_images(2, 40, 6), random_images(2, 40, 7)
    with torch.no_grad():
        assert torch.allclose(LPIPS(out)(x, y), LPIPS(weights)(x, y))


def test_lpips_missing_or_wrong_weights_are_clear(tmp_path):
    missing = tmp_path / "nowhere.pt"
    assert not lpips_available(missing)
    with pytest.raises(LPIPSWeightsMissing, match="build_lpips_weights"):
        LPIPS(missing)
    wrong = random_lpips_weights()
    del wrong["lin4.model.1.weight"]
    with pytest.raises(CheckpointError, match="lin4.model.1.weight"):
        LPIPS(wrong)


def test_lpips_rejects_small_images(lpips_net):
    with pytest.raises(ValueError, match="at least 31x31"):
        lpips_net(torch.zeros(1, 3, 16, 16), torch.zeros(1, 3, 16, 16))


# ---------------------------------------------------------------- ATE / RPE / goal errors


def test_ate_hand_computed():
    gt = np.array([[0, 0], [1, 0], [2, 0], [3, 0]], dtype=float)
    pred = gt + np.array([[0, 0], [0, 1], [0, 1], [3, 4]])  # errors 0, 1, 1, 5
    assert ate(pred, gt) == pytest.approx(math.sqrt((0 + 1 + 1 + 25) / 4))
    assert ate(gt, gt) == 0


def test_rpe_official_is_difference_of_displacements():
    gt = np.array([[0, 0], [1, 0], [2, 0], [3, 0]], dtype=float)
    pred = np.array([[0, 0], [1, 1], [2, 1], [2, 1]], dtype=float)
    # displacement errors: (0,1) -> 1, (0,0) -> 0, (-1,0) -> 1
    assert rpe(pred, gt) == pytest.approx(math.sqrt(2 / 3))
    shifted = gt + np.array([5.0, -2.0])  # a constant offset changes ATE but not RPE
    assert rpe(shifted, gt) == pytest.approx(0) and ate(shifted, gt) == pytest.approx(math.hypot(5, 2))


def test_rpe_with_yaw_uses_the_local_frame():
    # Same positions, one step: gt heading +x moves 1 forward; pred heading +y moves 1 along +x, which in
    # its own frame is 1 to the RIGHT: local displacements (1, 0) vs (0, -1), error sqrt(2).
    gt = np.array([[0, 0, 0], [1, 0, 0]], dtype=float)
    pred = np.array([[0, 0, math.pi / 2], [1, 0, math.pi / 2]], dtype=float)
    assert rpe(pred, gt) == pytest.approx(0)  # official: orientation ignored
    assert rpe(pred, gt, use_yaw=True) == pytest.approx(math.sqrt(2))
    # A trajectory and its rigidly rotated copy move the same way in their own frames.
    rot = np.array([[0, -1], [1, 0]], dtype=float)
    path = np.array([[0, 0, 0.3], [1, 0.2, 0.5], [1.5, 1, 1.2]])
    turned = np.concatenate([path[:, :2] @ rot.T, path[:, 2:] + math.pi / 2], 1)
    assert rpe(turned, path, use_yaw=True) == pytest.approx(0, abs=1e-12)
    with pytest.raises(ValueError, match="yaw"):
        rpe(pred[:, :2], gt[:, :2], use_yaw=True)


def test_trajectory_metrics_are_batched():
    rng = np.random.default_rng(0)
    pred, gt = rng.normal(size=(5, 8, 3)), rng.normal(size=(5, 8, 3))
    for fn in (ate, rpe):
        batched = fn(pred, gt)
        assert batched.shape == (5,)
        assert np.allclose(batched, [fn(pred[i], gt[i]) for i in range(5)])
    means = planning_metrics(pred, gt)
    assert means["ate"] == pytest.approx(ate(pred, gt).mean())
    assert set(means) == {"ate", "rpe_trans", "pos_diff_norm", "yaw_diff_norm"}


def test_goal_errors():
    pred = np.array([[[0, 0, 0], [3, 4, 3.0]]])
    goal = np.array([[0, 0, -3.0]])
    assert pos_diff_norm(pred, goal) == pytest.approx([5])
    assert yaw_diff_norm(pred, goal) == pytest.approx([2 * math.pi - 6])  # 6 rad wraps to -0.283


def _evo_trajectory(poses):
    trajectory = pytest.importorskip("evo.core.trajectory")
    xyz = np.concatenate([poses[:, :2], np.zeros((len(poses), 1))], 1)
    yaw = poses[:, 2]
    quat_wxyz = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], 1)
    return trajectory.PoseTrajectory3D(xyz, quat_wxyz, np.arange(len(poses), dtype=float))


def test_matches_evo():
    pytest.importorskip("evo")
    from evo.core import metrics
    from evo.main_ape import ape
    from evo.main_rpe import rpe as evo_rpe

    rng = np.random.default_rng(1)
    gt = np.cumsum(rng.normal(size=(8, 3)) * [1, 0.5, 0.4], 0)
    pred = gt + rng.normal(size=(8, 3)) * [0.4, 0.4, 0.3]
    official = pred.copy(), gt.copy()
    official[0][:, 2] = official[1][:, 2] = math.pi  # the official constant quaternion (0, 0, 0, 1)
    tp = metrics.PoseRelation.translation_part
    for (p, g), use_yaw in ((official, False), ((pred, gt), True)):
        ref, est = _evo_trajectory(g), _evo_trajectory(p)
        evo_ate = ape(ref, est, pose_relation=tp, align=False, correct_scale=False).stats["rmse"]
        evo_rpe_value = evo_rpe(ref, est, pose_relation=tp, delta=1, delta_unit=metrics.Unit.frames,
                                rel_delta_tol=0.1, all_pairs=False, align=False).stats["rmse"]
        assert ate(p, g) == pytest.approx(evo_ate, abs=1e-9)
        assert rpe(p, g, use_yaw=use_yaw) == pytest.approx(evo_rpe_value, abs=1e-9)


def test_capped_psnr_is_psnr_with_identical_images_at_the_cap():
    from nwm.metrics.image import PSNR_CAP_DB, capped_psnr, psnr
    a = torch.rand(3, 3, 8, 8) * 2 - 1
    b = a.clone()
    b[1] += 0.1
    b[2] += 1e-4  # 86 dB: capped too
    out = capped_psnr(b, a)
    assert out[0] == out[2] == PSNR_CAP_DB and torch.isinf(psnr(b, a)[0])
    assert out[1] == pytest.approx(float(psnr(b, a)[1])) and out[1] < PSNR_CAP_DB


def test_inception_features_have_torchvisions_layout_and_load_its_state_dict(tmp_path, live_inception):
    from nwm.metrics.fid import FIDWeightsMissing, load_fid_network
    net = live_inception()
    # torchvision's inception_v3 (IMAGENET1K_V1) has 27,161,264 parameters; its auxiliary head (768->128 1x1,
    # 128->768 5x5, each with batch norm, and a 768->1000 linear) and its 2048->1000 classifier are left out
    aux = 768 * 128 + 2 * 128 + 128 * 768 * 25 + 2 * 768 + 768 * 1000 + 1000
    assert sum(p.numel() for p in net.parameters()) == 27_161_264 - aux - (2048 * 1000 + 1000)
    state = {**net.state_dict(), "fc.weight": torch.zeros(1000, 2048), "AuxLogits.conv0.conv.weight": torch.zeros(1)}
    torch.save(state, tmp_path / "inception.pth")
    loaded = load_fid_network(tmp_path / "inception.pth")  # the classifier and the auxiliary head are ignored
    x = torch.rand(3, 3, 64, 64) * 2 - 1
    features = net(x)
    torch.testing.assert_close(loaded(x), features)
    assert features.shape == (3, 2048) and features.std(0).mean() > 1e-3  # alive, and differs between images
    with pytest.raises(FIDWeightsMissing, match="inception_v3_google"):
        load_fid_network(tmp_path / "absent.pth")


def test_frechet_distance_matches_the_closed_form_and_fid_of_a_set_with_itself_is_zero(live_inception):
    from nwm.metrics.fid import FID, frechet_distance
    mu1, mu2 = torch.tensor([0.0, 1.0, 2.0]), torch.tensor([1.0, 1.0, 0.0])
    v1, v2 = torch.tensor([1.0, 4.0, 9.0]), torch.tensor([4.0, 1.0, 1.0])
    expected = float(((mu1 - mu2) ** 2).sum() + ((v1.sqrt() - v2.sqrt()) ** 2).sum())  # diagonal Gaussians
    assert frechet_distance(mu1, torch.diag(v1), mu2, torch.diag(v2)) == pytest.approx(expected, rel=1e-9)
    fid = FID(live_inception())
    x = torch.rand(6, 3, 32, 32) * 2 - 1
    fid.add(x, model=x)
    assert abs(fid.value()) < 1e-3
    other = FID(fid.network)
    other.add(x, model=-x)
    assert other.value() > 1e-2


def test_paired_difference_matches_a_hand_computation():
    from nwm.metrics.stats import Z_95, paired_difference
    a, b = [3.0, 5.0, 4.0, 8.0], [1.0, 4.0, 4.0, 5.0]
    # differences 2, 1, 0, 3: mean 1.5, sample variance ((.5² + .5² + 1.5² + 1.5²) / 3) = 5/3
    d = paired_difference(a, b)
    se = (5 / 3) ** 0.5 / 2
    assert d.n == 4 and d.mean == pytest.approx(1.5) and d.se == pytest.approx(se)
    assert (d.lo, d.hi) == (pytest.approx(1.5 - Z_95 * se), pytest.approx(1.5 + Z_95 * se))
    assert paired_difference([1.0], [0.0]).as_json()["se"] is None  # one example: no spread to measure
    with pytest.raises(ValueError):
        paired_difference([1.0, 2.0], [1.0])


def test_gradient_energy_is_the_mean_squared_finite_differences_and_blur_lowers_the_sharpness_ratio():
    from nwm.metrics.image import gradient_energy, sharpness_ratio
    img = torch.zeros(1, 3, 4, 4)
    img[..., :, 2:] = 1.0  # one vertical edge of height 1: x-differences 1 at one of three columns
    assert gradient_energy(img).item() == pytest.approx(1 / 3)
    torch.manual_seed(0)
    sharp = torch.rand(2, 3, 32, 32) * 2 - 1
    blurred = torch.nn.functional.avg_pool2d(sharp, 3, 1, 1, count_include_pad=False)
    assert torch.allclose(sharpness_ratio(sharp, sharp), torch.ones(2))
    assert (sharpness_ratio(blurred, sharp) < 0.5).all()
