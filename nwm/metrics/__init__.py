"""Metrics: image errors (PSNR, SSIM, MSE) and sharpness (gradient energy), LPIPS when its weights are
present, the official planning trajectory errors (ATE, RPE, final position and yaw errors), and paired
differences with their standard errors."""
from nwm.metrics.image import gradient_energy, mse, psnr, sharpness_ratio, ssim
from nwm.metrics.lpips import LPIPS, lpips_available
from nwm.metrics.stats import PairedDiff, paired_difference
from nwm.metrics.trajectory import ate, planning_metrics, pos_diff_norm, rpe, yaw_diff_norm

__all__ = ["psnr", "ssim", "mse", "gradient_energy", "sharpness_ratio", "PairedDiff", "paired_difference",
           "LPIPS", "lpips_available", "ate", "rpe", "pos_diff_norm", "yaw_diff_norm", "planning_metrics"]
