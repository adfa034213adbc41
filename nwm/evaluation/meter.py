"""The hallucination meter without truth: does the spread of S samples predict the error of the frame shown?

On a user's own data there is no oracle, so the explorer reads the model's doubt from its samples: S predictions
of one frame with S seeds, and how much they disagree. This module measures whether that says anything, the way
the page uses it: the frame shown is sample 0, its error is against the truth, and the spread is read from the
first S samples (S = 2, 4, 8, nested: S = 2 is the first two of the eight).

Protocols on a split: one-shot predictions at horizons k (4 recorded context frames) and rollouts along the
recorded path (autoregressive, as the page's rollouts are), every step a frame. Spreads:
- ``pixel_std``: the per-pixel std of the decoded samples (0-255 levels, the page's "sample spread"), its mean;
- ``latent_std``: the std of the samples' latents before decoding (no decode needed for the others), its mean;
- ``coarse_std``: the per-pixel std after a 4x4 box blur of each sample (disagreement in layout, not texture).
For each: Spearman's rank correlation with the error per frame, the AUROC of the spread as a detector of the
worst quarter of frames, within an image the correlation of the pixel-std map with the error map, and a
reliability curve (spread deciles -> mean error), each with a bootstrap or standard-error interval. A world's
record chooses S, the spread and the flag's threshold (``choose``); another world is scored at those choices
against the first world's curve (``score_against``), as the explorer applies a shipped calibration.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from nwm.data.datasets import RolloutEvalDataset, TimeEvalDataset, TrajectorySplit, collate
from nwm.diffusion import DEFAULT_SAMPLER_KIND, DEFAULT_SAMPLER_STEPS

SAMPLE_COUNTS = (2, 4, 8)
SPREADS = ("pixel_std", "latent_std", "coarse_std")
WORST_FRACTION = 0.25      # the frames the flag should find: the worst quarter by error
BINS = 10                  # the reliability curve's spread deciles
BOOTSTRAP = 1000


@dataclass
class MeterSettings:
    horizons: tuple = (1, 4, 8)
    n_one_shot: int = 96
    n_rollouts: int = 48
    rollout_steps: int = 8          # the page's rollout of 8
    samples: tuple = SAMPLE_COUNTS
    sampler: str = DEFAULT_SAMPLER_KIND
    steps: int = DEFAULT_SAMPLER_STEPS
    batch_size: int = 64
    seed: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def most(self) -> int:
        return max(self.samples)


def to_levels(images: torch.Tensor) -> torch.Tensor:
    """Images in [-1, 1] -> 0-255 levels (float), as the page's uint8 frames are."""
    return ((images.float().clamp(-1, 1) + 1) * 127.5).round()


def frame_spreads(latents: torch.Tensor, levels: torch.Tensor, s: int) -> dict[str, torch.Tensor]:
    """The spreads of the first ``s`` samples: latents (S, N, C, h, w), decoded levels (S, N, 3, H, W) -> each
    kind (N,), and the per-pixel std map (N, H, W) under "map"."""
    lat, img = latents[:s].float(), levels[:s]
    pixel_map = img.std(0, unbiased=False).mean(1)                        # (N, H, W)
    coarse = F.avg_pool2d(img.flatten(0, 1), 4).unflatten(0, img.shape[:2])
    return {"pixel_std": pixel_map.mean((1, 2)), "latent_std": lat.std(0, unbiased=False).mean((1, 2, 3)),
            "coarse_std": coarse.std(0, unbiased=False).mean((1, 2, 3)), "map": pixel_map}


def frame_errors(shown: torch.Tensor, truth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The frame shown and the truth, levels (N, 3, H, W) -> RMSE (N,), PSNR (N,) and the error map (N, H, W)."""
    diff = shown - truth
    mse = diff.pow(2).mean((1, 2, 3)).clamp(min=1e-6)
    return mse.sqrt(), 10 * torch.log10(255.0 ** 2 / mse), diff.abs().mean(1)


def map_correlation(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pearson correlation of two maps per image (N, H, W) x2 -> (N,); 0 where either map is flat."""
    a, b = a.flatten(1) - a.flatten(1).mean(1, keepdim=True), b.flatten(1) - b.flatten(1).mean(1, keepdim=True)
    denom = (a.pow(2).sum(1) * b.pow(2).sum(1)).sqrt()
    return torch.where(denom > 0, (a * b).sum(1) / denom.clamp(min=1e-12), torch.zeros_like(denom))


class FrameBook:
    """Per frame: its error (RMSE, PSNR), its spreads for every S, and the within-image correlation per S."""

    def __init__(self, samples):
        self.samples = tuple(samples)
        self.rmse, self.psnr, self.horizon = [], [], []
        self.spread = {(s, kind): [] for s in self.samples for kind in SPREADS}
        self.within = {s: [] for s in self.samples}
        # the pictures of every frame, for the record's examples: truth, the frame shown, each S's std map
        self.truth, self.shown, self.maps = [], [], {s: [] for s in self.samples}

    def add(self, latents: torch.Tensor, levels: torch.Tensor, truth: torch.Tensor, horizon: int) -> None:
        """latents (S, N, C, h, w) and levels (S, N, 3, H, W) of S samples of N frames, truth (N, 3, H, W)."""
        rmse, psnr, error_map = frame_errors(levels[0], truth)
        self.rmse += rmse.tolist()
        self.psnr += psnr.tolist()
        self.horizon += [int(horizon)] * len(rmse)
        as_uint8 = lambda x: x.clamp(0, 255).to(torch.uint8).numpy()
        self.truth += list(as_uint8(truth.permute(0, 2, 3, 1)))
        self.shown += list(as_uint8(levels[0].permute(0, 2, 3, 1)))
        for s in self.samples:
            spreads = frame_spreads(latents, levels, s)
            for kind in SPREADS:
                self.spread[(s, kind)] += spreads[kind].tolist()
            self.within[s] += map_correlation(spreads["map"], error_map).tolist()
            self.maps[s] += list(as_uint8(spreads["map"]))

    def arrays(self, s: int, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.asarray(self.spread[(s, kind)]), np.asarray(self.rmse), np.asarray(self.psnr)


# ---------------------------------------------------------------------- sampling
def _samples(wm, run, n: int, s: int):
    """Run ``run(seed_offset)`` -> latents (N, ...) once per sample, stacked (S, N, ...)."""
    return torch.stack([run(i * 100_003) for i in range(s)])


def sample_one_shot(wm, split: TrajectorySplit, settings: MeterSettings, book: FrameBook, progress=None) -> None:
    ds = TimeEvalDataset(split, horizons=settings.horizons, n=settings.n_one_shot, seed=settings.seed)
    sampler = wm.sampler(settings.sampler, settings.steps)
    for start in range(0, len(ds), settings.batch_size):
        batch = collate(ds, range(start, min(len(ds), start + settings.batch_size)))
        context = wm.encode(batch["context"])
        last = batch["context_poses"][:, -1].numpy()
        for j, k in enumerate(settings.horizons):
            from nwm.data import actions as A
            deltas = torch.from_numpy(A.relative_pose(last, batch["target_poses"][:, j].numpy())).float()
            latents = _samples(wm, lambda off: wm.predict(context, deltas, int(k), sampler,
                                                          seed=settings.seed + start + off), len(deltas),
                               settings.most)
            levels = to_levels(wm.decode(latents.flatten(0, 1)).cpu()).unflatten(0, latents.shape[:2])
            book.add(latents.cpu(), levels, to_levels(batch["targets"][:, j]), k)
        if progress:
            progress(len(batch["context"]))


def sample_rollouts(wm, split: TrajectorySplit, settings: MeterSettings, book: FrameBook, progress=None) -> None:
    ds = RolloutEvalDataset(split, fps=4, steps=settings.rollout_steps, n=settings.n_rollouts, seed=settings.seed)
    sampler = wm.sampler(settings.sampler, settings.steps)
    for start in range(0, len(ds), settings.batch_size):
        batch = collate(ds, range(start, min(len(ds), start + settings.batch_size)))
        context = wm.encode(batch["context"])
        latents = _samples(wm, lambda off: wm.rollout(context, batch["frame_steps"], sampler,
                                                      seed=settings.seed + start + off).latents,
                           len(context), settings.most)                       # (S, N, T, C, h, w)
        for t in range(latents.shape[2]):
            lat_t = latents[:, :, t]
            levels = to_levels(wm.decode(lat_t.flatten(0, 1)).cpu()).unflatten(0, lat_t.shape[:2])
            book.add(lat_t.cpu(), levels, to_levels(batch["targets"][:, t]), t + 1)
        if progress:
            progress(len(context))


# ---------------------------------------------------------------------- statistics
def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = _average_ranks(np.asarray(a)), _average_ranks(np.asarray(b))
    return float(np.corrcoef(ra, rb)[0, 1]) if len(ra) > 2 and ra.std() > 0 and rb.std() > 0 else math.nan


def auroc(score: np.ndarray, positive: np.ndarray) -> float:
    """P(score of a positive > score of a negative), ties half (the Mann-Whitney form)."""
    pos, neg = score[positive], score[~positive]
    if not len(pos) or not len(neg):
        return math.nan
    ranks = _average_ranks(np.concatenate([pos, neg]))
    return float((ranks[:len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def _average_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n, ties sharing their mean rank."""
    _, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
    last = np.cumsum(counts)
    return ((last - counts + 1 + last) / 2)[inverse]


def bootstrap(stat, *arrays, seed: int = 0, n: int = BOOTSTRAP) -> dict:
    """The statistic on ``arrays`` (resampled together, frames with replacement) and its 95 % percentile interval."""
    rng = np.random.default_rng(seed)
    value = stat(*arrays)
    draws = []
    for _ in range(n):
        idx = rng.integers(0, len(arrays[0]), len(arrays[0]))
        draws.append(stat(*(a[idx] for a in arrays)))
    draws = np.asarray([d for d in draws if not math.isnan(d)])
    lo, hi = (np.percentile(draws, [2.5, 97.5]) if len(draws) else (math.nan, math.nan))
    return {"value": _num(value), "lo": _num(lo), "hi": _num(hi)}


def _num(v) -> float | None:
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else round(float(v), 4)


def mean_se(values) -> dict:
    v = np.asarray(values, np.float64)
    return {"mean": _num(v.mean()) if len(v) else None,
            "se": _num(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else None, "n": int(len(v))}


def reliability(spread: np.ndarray, rmse: np.ndarray, psnr: np.ndarray, edges=None) -> dict:
    """Spread bins (deciles of ``spread`` unless ``edges`` are given) -> the mean error in each, with its SE."""
    if edges is None:
        edges = np.unique(np.quantile(spread, np.linspace(0, 1, BINS + 1)))
    inner = np.asarray(edges)[1:-1]
    which = np.searchsorted(inner, spread, side="right")
    bins = []
    for b in range(len(edges) - 1):
        inside = which == b
        bins.append({"spread_lo": _num(edges[b]), "spread_hi": _num(edges[b + 1]),
                     "spread_mean": _num(spread[inside].mean()) if inside.any() else None,
                     "rmse": mean_se(rmse[inside]), "psnr": mean_se(psnr[inside])})
    return {"edges": [round(float(e), 4) for e in edges], "bins": bins}


def youden_threshold(spread: np.ndarray, worst: np.ndarray) -> float:
    """The spread above which a frame is flagged: the cut that best separates the worst quarter (Youden's J)."""
    best, cut = -1.0, float(np.median(spread))
    for c in np.unique(np.quantile(spread, np.linspace(0.05, 0.95, 91))):
        flagged = spread >= c
        j = flagged[worst].mean() - flagged[~worst].mean()
        if j > best:
            best, cut = j, float(c)
    return cut


def calibration(spread: np.ndarray, rmse: np.ndarray, psnr: np.ndarray, within, horizon, seed: int = 0) -> dict:
    """How well a spread predicts the error of the frames of one protocol (the worst quarter by RMSE). Both grow
    with the horizon (the rollout's step), so ``spearman_within_horizon`` asks the harder question too: among
    frames of one horizon, the mean of the rank correlations."""
    worst = rmse >= np.quantile(rmse, 1 - WORST_FRACTION)
    horizon = np.asarray(horizon)
    per_horizon = [spearman(spread[horizon == h], rmse[horizon == h]) for h in np.unique(horizon)]
    return {"n": int(len(spread)),
            "spearman": bootstrap(spearman, spread, rmse, seed=seed),
            "spearman_within_horizon": mean_se([v for v in per_horizon if not math.isnan(v)]),
            "auroc_worst_quarter": bootstrap(lambda s, w: auroc(s, w.astype(bool)), spread, worst, seed=seed),
            "within_image_correlation": mean_se(within),
            "reliability": reliability(spread, rmse, psnr)}


def flag_scores(spread: np.ndarray, rmse: np.ndarray, threshold: float, worst_rmse: float) -> dict:
    """The flag (spread >= threshold) against the frames with error at least ``worst_rmse``."""
    flagged, worst = spread >= threshold, rmse >= worst_rmse
    hits = int((flagged & worst).sum())
    return {"threshold": round(float(threshold), 4), "worst_rmse": round(float(worst_rmse), 4),
            "flagged_fraction": _num(flagged.mean()), "precision": _num(hits / flagged.sum()) if flagged.any() else None,
            "recall": _num(hits / worst.sum()) if worst.any() else None}


# ---------------------------------------------------------------------- a world's record
PROTOCOLS = ("rollouts", "one_shot")   # the first is what the page shows: its choices are made there


def measure(wm, split: TrajectorySplit, settings: MeterSettings, progress: bool = True) -> dict:
    """Sample both protocols on ``split``; every spread's calibration per S, and the frames' raw scores."""
    from tqdm.auto import tqdm
    books = {p: FrameBook(settings.samples) for p in PROTOCOLS}
    bar = tqdm(total=settings.n_rollouts + settings.n_one_shot, desc="meter", disable=not progress)
    sample_rollouts(wm, split, settings, books["rollouts"], bar.update)
    sample_one_shot(wm, split, settings, books["one_shot"], bar.update)
    bar.close()
    out = {}
    for protocol, book in books.items():
        out[protocol] = {"n_frames": len(book.rmse), "by_samples": {
            str(s): {kind: calibration(*book.arrays(s, kind), book.within[s], book.horizon, seed=settings.seed)
                     for kind in SPREADS}
            for s in settings.samples}}
        out[protocol]["_book"] = book
    return out


def choose(record: dict) -> dict:
    """The meter's settings, from a validation world's record: the spread and S with the best AUROC on the page's
    protocol (rollouts), then the fewest samples whose AUROC lies within that one's 95 % interval (each sample
    costs a prediction); the flag's threshold (Youden's J there) and the curve that turns a spread into an
    expected error."""
    table = record["rollouts"]["by_samples"]
    scored = [(table[s][k]["auroc_worst_quarter"]["value"] or 0.0, int(s), k) for s in table for k in table[s]]
    best_auc, best_s, best_kind = max(scored)
    floor = table[str(best_s)][best_kind]["auroc_worst_quarter"]["lo"]
    s = min(n for auc, n, k in scored if k == best_kind and auc >= floor)
    book = record["rollouts"]["_book"]
    spread, rmse, psnr = book.arrays(s, best_kind)
    worst_rmse = float(np.quantile(rmse, 1 - WORST_FRACTION))
    threshold = youden_threshold(spread, rmse >= worst_rmse)
    curve = reliability(spread, rmse, psnr)
    return {"samples": s, "spread": best_kind, "threshold": round(threshold, 4), "worst_rmse": round(worst_rmse, 4),
            "edges": curve["edges"],
            "expected_psnr": [b["psnr"]["mean"] for b in curve["bins"]],
            "expected_rmse": [b["rmse"]["mean"] for b in curve["bins"]],
            "spread_means": [b["spread_mean"] for b in curve["bins"]],
            "best": {"samples": best_s, "spread": best_kind, "auroc": best_auc},
            "flag_on_validation": flag_scores(spread, rmse, threshold, worst_rmse)}


def score_against(record: dict, chosen: dict) -> dict:
    """Another world's frames at the chosen S and spread, against the validation curve: how far the expected
    error (the curve's bin means) lies from the error seen in each bin, and the flag at the chosen threshold
    (the worst quarter as the validation world's error, and as this world's own)."""
    out = {}
    for protocol in PROTOCOLS:
        book = record[protocol]["_book"]
        spread, rmse, psnr = book.arrays(chosen["samples"], chosen["spread"])
        edges = list(chosen["edges"])
        seen = reliability(spread, rmse, psnr, edges=[-math.inf, *edges[1:-1], math.inf])
        gaps = [(b["psnr"]["mean"] - e) for b, e in zip(seen["bins"], chosen["expected_psnr"])
                if b["psnr"]["mean"] is not None and e is not None]
        out[protocol] = {"calibration": record[protocol]["by_samples"][str(chosen["samples"])][chosen["spread"]],
                         "against_validation_curve": {
                             "bins": seen["bins"], "expected_psnr": chosen["expected_psnr"],
                             "mean_abs_gap_db": _num(np.mean(np.abs(gaps))) if gaps else None,
                             "mean_gap_db": _num(np.mean(gaps)) if gaps else None},
                         "flag_validation_worst": flag_scores(spread, rmse, chosen["threshold"], chosen["worst_rmse"]),
                         "flag_own_worst": flag_scores(spread, rmse, chosen["threshold"],
                                                       float(np.quantile(rmse, 1 - WORST_FRACTION)))}
    return out


def confident_and_wrong(book: FrameBook, s: int, kind: str, threshold: float, worst_rmse: float, n: int = 6) -> list:
    """Indices of the frames the meter misses worst: below the flag's threshold, largest error (the docs'
    examples of where it fails)."""
    spread, rmse, _ = book.arrays(s, kind)
    missed = np.flatnonzero((spread < threshold) & (rmse >= worst_rmse))
    return missed[np.argsort(-rmse[missed])][:n].tolist()


def examples_png(path, book: FrameBook, indices: list, s: int) -> None:
    """One row per frame: the truth, the frame shown, |error| and the std map of S samples (both on the page's
    heat scale: server.engine.SPREAD_FULL_SCALE levels at the top)."""
    import cv2
    heat = lambda m: cv2.cvtColor(cv2.applyColorMap(np.clip(m * (255 / 64.0), 0, 255).astype(np.uint8),
                                                     cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)
    rows = []
    for i in indices:
        truth, shown = book.truth[i], book.shown[i]
        error = np.abs(shown.astype(np.int16) - truth.astype(np.int16)).mean(-1)
        rows.append(np.concatenate([truth, shown, heat(error), heat(book.maps[s][i].astype(np.float32))], 1))
    if rows:
        grid = np.concatenate(rows, 0)
        grid = cv2.resize(grid, (grid.shape[1] * 2, grid.shape[0] * 2), interpolation=cv2.INTER_NEAREST)
        cv2.imwrite(str(path), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
