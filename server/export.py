"""Export a rollout: GIF (Pillow) and browser-playable H.264 mp4 (imageio-ffmpeg's own ffmpeg), each frame
with its action overlay (step, dx, dy, dyaw, PSNR); files are written atomically into
``<data_dir>/exports``."""
from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from nwm.data.trajectory_folder import atomic_write_bytes


def _label(canvas: np.ndarray, text: str, org, scale: float = 0.4) -> None:
    cv2.putText(canvas, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(canvas, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)


def overlay_frames(result, scale: int = 4, truth: bool = True) -> list[np.ndarray]:
    """One uint8 RGB canvas per prediction: [prediction | truth] upscaled, with the action text below."""
    frames = []
    has_truth = truth and result.truth is not None
    for i in range(result.n_pred):
        tiles = [result.pred[0, i]] + ([result.truth[i]] if has_truth else [])
        row = np.concatenate([cv2.resize(t, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
                              for t in tiles], 1)
        h, w = row.shape[:2]
        band = 44
        canvas = np.zeros((h + band, w + (w % 2), 3), np.uint8)   # even sizes for yuv420p
        canvas[:h, :w] = row
        dx, dy, dyaw = result.pred_steps[i]
        _label(canvas, "imagined", (4, 14))
        if has_truth:
            _label(canvas, "truth", (w // 2 + 4, 14))
        _label(canvas, f"step {i + 1}/{result.n_pred}  dx {dx:+.2f} m  dy {dy:+.2f} m  dyaw {np.degrees(dyaw):+.0f} deg",
               (4, h + 16))
        extra = f"PSNR {result.psnr[i]:.1f} dB  SSIM {result.ssim[i]:.2f}" if result.psnr else "no truth"
        _label(canvas, f"seed {result.spec.seed}  {result.spec.sampler}{result.spec.sampler_steps}  {extra}",
               (4, h + 36))
        if canvas.shape[0] % 2:
            canvas = np.concatenate([canvas, np.zeros((1, canvas.shape[1], 3), np.uint8)], 0)
        frames.append(canvas)
    return frames


def gif_bytes(frames: list[np.ndarray], fps: float) -> bytes:
    from PIL import Image
    images = [Image.fromarray(f) for f in frames]
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return buf.getvalue()


def mp4_bytes(frames: list[np.ndarray], fps: float, tmp_dir=None) -> bytes:
    """``tmp_dir``: where ffmpeg writes its temporary file (the exports folder: nothing outside it)."""
    import imageio.v2 as imageio
    if tmp_dir is not None:
        Path(tmp_dir).mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".mp4-", suffix=".mp4", dir=tmp_dir)
    os.close(fd)
    try:
        writer = imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                    pixelformat="yuv420p", macro_block_size=2,
                                    ffmpeg_params=["-movflags", "+faststart", "-preset", "veryfast"],
                                    ffmpeg_log_level="error")
        # A single frame makes a 0-length video; show each frame at least a few ticks.
        for f in frames:
            writer.append_data(f)
        writer.close()
        return Path(tmp).read_bytes()
    finally:
        os.unlink(tmp)


def export_rollout(result, fmt: str, root: Path, fps: float = 4.0, scale: int = 4, truth: bool = True) -> Path:
    frames = overlay_frames(result, scale, truth)
    data = gif_bytes(frames, fps) if fmt == "gif" else mp4_bytes(frames, fps, tmp_dir=root)
    path = Path(root) / f"{result.id}-{scale}x-{'t' if truth else 'p'}-{fps:g}fps.{fmt}"
    atomic_write_bytes(path, data)
    return path
