"""Per-image metrics on the project's image tensors: MSE, PSNR, SSIM and gradient energy (sharpness).

Inputs are float tensors (N, 3, H, W) with pixels in [-1, 1] (docs/design.md, Images; ``nwm.data.transforms`` turns
uint8 frames into them). Every metric returns one value per image, shape (N,), so callers can average,
compare or rank as they need.

The [-1, 1] range spans 2.0, so PSNR and SSIM here equal the standard ones computed on the [0, 255]
scale with data range 255: both depend only on the error relative to the range.
"""
from __future__ import annotations

import torch

DATA_RANGE = 2.0  # [-1, 1]
# Where a finite PSNR is needed (means over a set, an energy, the page's meter), identical images (a stopped
# robot, a perfect copy) count as this many dB instead of +inf, which would swamp every mean.
PSNR_CAP_DB = 60.0

# SSIM constants of Wang et al. (2004), as skimage's structural_similarity(gaussian_weights=True,
# sigma=1.5, use_sample_covariance=False): an 11-tap Gaussian (radius int(3.5 * 1.5 + 0.5) = 5).
SSIM_SIGMA = 1.5
SSIM_WINDOW = 11
SSIM_K1, SSIM_K2 = 0.01, 0.03


def _check_pair(pred: torch.Tensor, target: torch.Tensor) -> None:
    if pred.ndim != 4 or pred.shape[1] != 3 or pred.shape != target.shape:
        raise ValueError("expected two image batches of the same shape (N, 3, H, W), got "
                         f"{tuple(pred.shape)} and {tuple(target.shape)}")


def mse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared error per image, in [-1, 1] units: (N, 3, H, W) x2 -> (N,)."""
    _check_pair(pred, target)
    return (pred.float() - target.float()).pow(2).mean(dim=(1, 2, 3))


def psnr(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Peak signal-to-noise ratio per image in dB, (N,); data range 255 on the [0, 255] scale.

    Identical images give +inf (no cap): a finite stand-in would silently bias averages, so callers that
    average over a set decide how to treat perfect predictions.
    """
    return 10 * torch.log10(DATA_RANGE ** 2 / mse(pred, target))


def capped_psnr(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """PSNR per image (N,), identical images at ``PSNR_CAP_DB``."""
    return psnr(pred, target).clamp(max=PSNR_CAP_DB)


def _gaussian_taps(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    # (SSIM_WINDOW,) normalised 1-D Gaussian, as scipy.ndimage.gaussian_filter builds it.
    offsets = torch.arange(SSIM_WINDOW, dtype=dtype, device=device) - SSIM_WINDOW // 2
    taps = torch.exp(-0.5 * (offsets / SSIM_SIGMA) ** 2)
    return taps / taps.sum()


def _gaussian_band(size: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    # (size - 10, size): row i holds the Gaussian taps at columns i..i+10, so band @ signal filters
    # a signal of length ``size`` at every position where the whole window fits.
    taps = _gaussian_taps(dtype, device)
    rows = torch.arange(size - SSIM_WINDOW + 1, device=device)
    band = torch.zeros(len(rows), size, dtype=dtype, device=device)
    band[rows[:, None], rows[:, None] + torch.arange(SSIM_WINDOW, device=device)] = taps
    return band


def _gaussian_blur_valid(maps: torch.Tensor) -> torch.Tensor:
    # (M, H, W) -> (M, H-10, W-10): separable Gaussian, only where the window fits. skimage filters
    # with reflected borders but then crops that same 5-pixel strip, so 'valid' is identical. Two
    # band-matrix products run ~10x faster on CPU than conv2d over M single-channel maps.
    h, w = maps.shape[-2:]
    return _gaussian_band(h, maps.dtype, maps.device) @ maps @ _gaussian_band(w, maps.dtype, maps.device).T


def ssim(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Structural similarity per image, (N,): Gaussian-window SSIM per channel, averaged over channels.

    Matches skimage ``structural_similarity(..., channel_axis=-1, gaussian_weights=True, sigma=1.5,
    use_sample_covariance=False, data_range=2.0)`` on [-1, 1] images (equivalently data_range=255 on
    [0, 255]). Images need H, W >= 11. float64 inputs are computed in float64, others in float32.
    """
    _check_pair(pred, target)
    n, c, h, w = pred.shape
    if h < SSIM_WINDOW or w < SSIM_WINDOW:
        raise ValueError(f"SSIM needs images of at least {SSIM_WINDOW}x{SSIM_WINDOW} pixels, got {h}x{w}")
    dtype = torch.float64 if pred.dtype == torch.float64 else torch.float32
    x = pred.to(dtype).reshape(n * c, h, w)
    y = target.to(dtype).reshape(n * c, h, w)
    # One blur call for the five local moments: E[x], E[y], E[x²], E[y²], E[xy].
    moments = _gaussian_blur_valid(torch.cat([x, y, x * x, y * y, x * y]))
    mu_x, mu_y, e_xx, e_yy, e_xy = moments.chunk(5)
    var_x, var_y, cov_xy = e_xx - mu_x * mu_x, e_yy - mu_y * mu_y, e_xy - mu_x * mu_y
    c1, c2 = (SSIM_K1 * DATA_RANGE) ** 2, (SSIM_K2 * DATA_RANGE) ** 2
    ssim_map = ((2 * mu_x * mu_y + c1) * (2 * cov_xy + c2)) / (
        (mu_x * mu_x + mu_y * mu_y + c1) * (var_x + var_y + c2))
    # Equal-sized channel maps: the mean over (C, H', W') is the mean of the per-channel means.
    return ssim_map.reshape(n, -1).mean(dim=1)


def gradient_energy(images: torch.Tensor) -> torch.Tensor:
    """Sharpness per image, (N,): the mean squared finite difference along x plus that along y, in [-1, 1]
    units. A blur (a mean frame, an average of nearby views) has less of it than the frames it averages."""
    if images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"expected an image batch (N, 3, H, W), got {tuple(images.shape)}")
    x = images.float()
    return (x[..., :, 1:] - x[..., :, :-1]).pow(2).mean(dim=(1, 2, 3)) + \
        (x[..., 1:, :] - x[..., :-1, :]).pow(2).mean(dim=(1, 2, 3))


def sharpness_ratio(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per image (N,): the gradient energy of ``pred`` over that of ``target`` (1: as sharp as the truth; a
    hedging, blurred prediction scores below 1). Summaries take the median over examples."""
    _check_pair(pred, target)
    return gradient_energy(pred) / gradient_energy(target).clamp(min=1e-12)
