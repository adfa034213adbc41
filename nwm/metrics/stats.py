"""Paired differences with their standard errors: every stated difference between two scores of the same
examples (the model against a baseline) comes with its uncertainty."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

Z_95 = 1.959964  # two-sided 95 % normal quantile


@dataclass(frozen=True)
class PairedDiff:
    """Mean of a - b over paired examples, its standard error (std of the differences / sqrt(n)) and the 95 %
    normal interval mean +- 1.96 se. ``se`` is NaN for fewer than two examples."""
    mean: float
    se: float
    lo: float
    hi: float
    n: int

    def as_json(self) -> dict:
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(self).items()}


def paired_difference(a, b) -> PairedDiff:
    """The paired difference a - b of two equal-length sequences of per-example scores."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape or a.ndim != 1 or not len(a):
        raise ValueError(f"expected two non-empty 1-D score sequences of one length, got {a.shape} and {b.shape}")
    d = a - b
    mean = float(d.mean())
    se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.nan
    return PairedDiff(mean, se, mean - Z_95 * se, mean + Z_95 * se, len(d))
