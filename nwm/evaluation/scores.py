"""Per-example score books: every image set (the model, each baseline and null) scored by every metric, kept
per example so that summaries can be means (medians for the sharpness ratio) and every stated difference a
paired one with its standard error (``nwm.metrics.stats.paired_difference``)."""
from __future__ import annotations

from collections import defaultdict

import numpy as np
import torch

from nwm.metrics.image import capped_psnr, sharpness_ratio, ssim
from nwm.metrics.stats import paired_difference

# The differences a one-shot horizon states: the model against each baseline and null.
ONE_SHOT_PAIRS = (("model", "copy"), ("model", "mean"), ("model", "blur"), ("model", "shuffled"))
# ... and the official sampler against the default path, on the examples both scored.
OFFICIAL_PAIR = ("official", "model")
ROLLOUT_PAIRS = (("model", "mean"), ("model", "copy"))
PAIRED_METRICS = ("psnr", "ssim", "hit", "hard_hit")  # hit: coarse retrieval, hard_hit: hard retrieval
MEDIAN_METRICS = ("sharpness",)


def image_scores(pred, target, distances=None) -> dict:
    """Per image (N,): PSNR, SSIM, the sharpness ratio, and each perceptual distance given
    (``nwm.metrics.perceptual``)."""
    scores = {"psnr": capped_psnr(pred, target), "ssim": ssim(pred, target), "sharpness": sharpness_ratio(pred, target)}
    for name, distance in (distances or {}).items():
        scores[name] = distance(pred, target).float()
    return scores


class ScoreBook:
    """Scores per (source, metric), one value per example in the order the examples were scored."""

    def __init__(self):
        self.values: dict[tuple[str, str], list] = defaultdict(list)

    def add(self, source: str, metric: str, values) -> None:
        values = values.tolist() if isinstance(values, (torch.Tensor, np.ndarray)) else list(values)
        self.values[source, metric] += [float(v) for v in values]

    def add_images(self, source: str, pred, target, distances=None) -> None:
        for metric, values in image_scores(pred, target, distances).items():
            self.add(source, metric, values)

    def get(self, source: str, metric: str) -> np.ndarray:
        return np.asarray(self.values.get((source, metric), []), np.float64)

    def summary(self) -> dict:
        """{'<source>_<metric>': mean (median for the sharpness ratio)} of every non-empty list."""
        return {f"{s}_{m}": float(np.median(v) if m in MEDIAN_METRICS else np.mean(v))
                for (s, m), v in self.values.items() if v}

    def differences(self, pairs, metrics=PAIRED_METRICS) -> dict:
        """{'<a>-<b>': {metric: PairedDiff json}} over the examples both sources scored (the first n)."""
        out = {}
        for a, b in pairs:
            rows = {}
            for metric in metrics:
                x, y = self.get(a, metric), self.get(b, metric)
                n = min(len(x), len(y))
                if n:
                    rows[metric] = paired_difference(x[:n], y[:n]).as_json()
            if rows:
                out[f"{a}-{b}"] = rows
        return out


class StepBook:
    """Rollout scores per (source, metric): one (n, T) block per batch, summarised per step."""

    def __init__(self):
        self.blocks: dict[tuple[str, str], list] = defaultdict(list)

    def add_images(self, source: str, pred, target, distances=None) -> None:
        """``pred`` and ``target`` (n, T, 3, H, W)."""
        n, t = target.shape[:2]
        for metric, values in image_scores(pred.flatten(0, 1), target.flatten(0, 1), distances).items():
            self.blocks[source, metric].append(values.view(n, t).double())

    def get(self, source: str, metric: str) -> torch.Tensor:
        return torch.cat(self.blocks[source, metric])

    def per_step(self) -> dict:
        """{'<source>_<metric>': [value per step]}: means, medians for the sharpness ratio."""
        summarise = lambda m, v: np.median(v, 0) if m in MEDIAN_METRICS else v.mean(0)
        return {f"{s}_{m}": summarise(m, self.get(s, m).numpy()).tolist() for (s, m) in self.blocks}

    def differences(self, pairs, metrics=("psnr", "ssim")) -> dict:
        """{'<a>-<b>': {metric: [PairedDiff json per step]}}."""
        out = {}
        for a, b in pairs:
            if (a, metrics[0]) in self.blocks and (b, metrics[0]) in self.blocks:
                out[f"{a}-{b}"] = {m: [paired_difference(x, y).as_json()
                                       for x, y in zip(self.get(a, m).T.numpy(), self.get(b, m).T.numpy())]
                                   for m in metrics}
        return out
