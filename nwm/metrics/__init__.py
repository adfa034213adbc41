"""Metrics: image errors (PSNR, SSIM, MSE), LPIPS when its weights are present, and the official
planning trajectory errors (ATE, RPE, final position and yaw errors)."""
from nwm.metrics.image import mse, psnr, ssim
from nwm.metrics.lpips import LPIPS, lpips_available
from nwm.metrics.trajectory import ate, planning_metrics, pos_diff_norm, rpe, yaw_diff_norm

__all__ = ["psnr", "ssim", "mse", "LPIPS", "lpips_available", "ate", "rpe", "pos_diff_norm",
           "yaw_diff_norm", "planning_metrics"]
