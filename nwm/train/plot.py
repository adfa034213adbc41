"""``nwm train plot``: loss curves of a training run's JSONL log as a PNG (drawn with OpenCV)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from nwm.train.common import read_jsonl

_COLOURS = [(31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14)]


def _series(rows, key):
    pts = [(r["step"], r[key]) for r in rows if key in r and r[key] is not None and np.isfinite(r[key])]
    return np.array(pts, np.float64).reshape(-1, 2)


def plot_log(log_path, out_png, keys=None, size=(900, 420)) -> Path:
    """Curves of ``keys`` (default: every loss-like key) against step, log-scaled y."""
    rows = read_jsonl(log_path)
    if not rows:
        raise ValueError(f"{log_path} has no records to plot")
    keys = keys or sorted({k for r in rows for k in r if "loss" in k or k.endswith("psnr")})
    w, h = size
    margin = 60
    img = np.full((h, w, 3), 255, np.uint8)
    series = {k: _series(rows, k) for k in keys}
    series = {k: s for k, s in series.items() if len(s)}
    if not series:
        raise ValueError(f"{log_path} has none of the keys {keys}")
    all_pts = np.concatenate(list(series.values()))
    x0, x1 = all_pts[:, 0].min(), max(all_pts[:, 0].max(), all_pts[:, 0].min() + 1)
    logy = np.log10(np.clip(all_pts[:, 1], 1e-8, None))
    y0, y1 = logy.min(), max(logy.max(), logy.min() + 1e-3)
    to_px = lambda s: np.stack([margin + (s[:, 0] - x0) / (x1 - x0) * (w - 2 * margin),
                                h - margin - (np.log10(np.clip(s[:, 1], 1e-8, None)) - y0) / (y1 - y0) * (h - 2 * margin)], 1)
    cv2.rectangle(img, (margin, margin), (w - margin, h - margin), (0, 0, 0), 1)
    for i, (key, s) in enumerate(series.items()):
        colour = _COLOURS[i % len(_COLOURS)][::-1]
        cv2.polylines(img, [to_px(s).astype(np.int32)], False, colour, 2, cv2.LINE_AA)
        cv2.putText(img, f"{key} (last {s[-1, 1]:.4g})", (margin + 10, margin + 20 + 18 * i),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    for frac in (0.0, 0.5, 1.0):
        cv2.putText(img, f"{x0 + frac * (x1 - x0):.0f}", (int(margin + frac * (w - 2 * margin)) - 15, h - margin + 20),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, f"{10 ** (y0 + frac * (y1 - y0)):.3g}", (5, int(h - margin - frac * (h - 2 * margin))),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "step", (w // 2, h - 15), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_png), img)
    return out_png
