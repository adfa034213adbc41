"""``nwm train plot``: a training run's JSONL log as a PNG (drawn with OpenCV): its loss curves, and for a world
model its action sensitivity (the test loss with shuffled actions minus with the true ones), which says whether the
model has started to use its actions."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from nwm.train.common import read_jsonl

_COLOURS = [(31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14)]
SENSITIVITY = "action_sensitivity"
MARGIN = 60


def _series(rows, key):
    pts = [(r["step"], r[key]) for r in rows if key in r and r[key] is not None and np.isfinite(r[key])]
    return np.array(pts, np.float64).reshape(-1, 2)


def _text(img, text, xy, colour=(0, 0, 0), scale=0.45) -> None:
    cv2.putText(img, text, xy, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def _panel(series: dict, size, log: bool, title: str = "") -> np.ndarray:
    """Curves of ``series`` ({key: (N, 2) step, value}) against step; y log-scaled, or linear with a zero line."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    all_pts = np.concatenate(list(series.values()))
    x0, x1 = all_pts[:, 0].min(), max(all_pts[:, 0].max(), all_pts[:, 0].min() + 1)
    ys = np.log10(np.clip(all_pts[:, 1], 1e-8, None)) if log else np.append(all_pts[:, 1], 0.0)
    y0, y1 = ys.min(), max(ys.max(), ys.min() + 1e-3)
    to_y = (lambda v: np.log10(np.clip(v, 1e-8, None))) if log else (lambda v: v)
    to_px = lambda s: np.stack([MARGIN + (s[:, 0] - x0) / (x1 - x0) * (w - 2 * MARGIN),
                                h - MARGIN - (to_y(s[:, 1]) - y0) / (y1 - y0) * (h - 2 * MARGIN)], 1)
    cv2.rectangle(img, (MARGIN, MARGIN), (w - MARGIN, h - MARGIN), (0, 0, 0), 1)
    if not log:   # the line a model that ignores its actions sits on
        zero = int(h - MARGIN - (0.0 - y0) / (y1 - y0) * (h - 2 * MARGIN))
        cv2.line(img, (MARGIN, zero), (w - MARGIN, zero), (160, 160, 160), 1)
    for i, (key, s) in enumerate(series.items()):
        colour = _COLOURS[i % len(_COLOURS)][::-1]
        cv2.polylines(img, [to_px(s).astype(np.int32)], False, colour, 2, cv2.LINE_AA)
        _text(img, f"{key} (last {s[-1, 1]:.4g})", (MARGIN + 10, MARGIN + 20 + 18 * i), colour, 0.5)
    for frac in (0.0, 0.5, 1.0):
        _text(img, f"{x0 + frac * (x1 - x0):.0f}", (int(MARGIN + frac * (w - 2 * MARGIN)) - 15, h - MARGIN + 20))
        tick = y0 + frac * (y1 - y0)
        _text(img, f"{10 ** tick if log else tick:.3g}", (5, int(h - MARGIN - frac * (h - 2 * MARGIN))))
    _text(img, "step", (w // 2, h - 15), scale=0.5)
    if title:
        _text(img, title, (MARGIN, MARGIN - 15), scale=0.5)
    return img


def plot_log(log_path, out_png, keys=None, size=(900, 420)) -> Path:
    """Curves of ``keys`` (default: every loss-like key) against step, log-scaled y; below them, when the log has
    it, the action sensitivity on a linear scale with its zero line."""
    rows = read_jsonl(log_path)
    if not rows:
        raise ValueError(f"{log_path} has no records to plot")
    keys = keys or sorted({k for r in rows for k in r if "loss" in k or k.endswith("psnr")})
    series = {k: s for k in keys if len(s := _series(rows, k))}
    if not series:
        raise ValueError(f"{log_path} has none of the keys {keys}")
    panels = [_panel(series, size, log=True)]
    sensitivity = _series(rows, SENSITIVITY)
    if len(sensitivity):
        panels.append(_panel({SENSITIVITY: sensitivity}, (size[0], size[1] * 2 // 3), log=False,
                             title="test loss with shuffled actions minus with the true ones: above 0, the model "
                                   "uses its actions"))
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_png), np.concatenate(panels, 0))
    return out_png
