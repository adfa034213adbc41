"""The perceptual distances the official code reports and plans with, loaded from local files only.

Each loader returns ``distance(pred, target) -> (N,)`` on [-1, 1] images (N, 3, H, W) (``target`` may be
one image, compared with every ``pred``), lower = more alike, or raises ``FileNotFoundError`` /
``ImportError`` with a sentence that says what is missing and where it goes. ``nwm eval`` reports every
distance whose files are present and lists the others as skipped; the planner's ``lpips`` and
``dreamsim`` similarities are minus these distances.
"""
from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Callable

import torch

from nwm.checkpoints import SHIPPED_DIR

Distance = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
DREAMSIM_DIR = SHIPPED_DIR / "dreamsim"
PERCEPTUAL = ("lpips", "dreamsim")


def load_lpips(weights=None) -> Distance:
    """LPIPS-Alex (``nwm.metrics.lpips``), from ``weights`` (default ``checkpoints/lpips/alexnet_lpips.pt``)."""
    from nwm.metrics.lpips import DEFAULT_WEIGHTS, LPIPS, lpips_available
    path = weights or DEFAULT_WEIGHTS
    if not lpips_available(path):
        raise FileNotFoundError(f"LPIPS needs the LPIPS-Alex weights at {path}; see nwm/metrics/lpips.py for "
                                "how to build that file.")
    net = LPIPS(path)
    return lambda pred, target: net(pred, target.to(pred.device))


def load_dreamsim(cache_dir=None) -> Distance:
    """DreamSim (Fu et al., 2023) through its own package, from weights already in ``cache_dir`` (default
    ``checkpoints/dreamsim``, the package's ``cache_dir`` layout): nothing is downloaded. Images go in as
    the package expects them, [0, 1] at 224x224."""
    cache = Path(cache_dir or DREAMSIM_DIR)
    if importlib.util.find_spec("dreamsim") is None:
        raise ImportError("DreamSim needs the dreamsim package (pip install dreamsim; it also needs a "
                          f"torchvision that imports beside this torch) and its weights in {cache}.")
    if not cache.is_dir() or not any(cache.iterdir()):
        raise FileNotFoundError(f"DreamSim needs its weights in {cache} (the folder dreamsim(pretrained=True, "
                                "cache_dir=...) fills where it can download).")
    from dreamsim import dreamsim
    model, _ = dreamsim(pretrained=True, cache_dir=str(cache), device="cpu")
    to_input = lambda x: torch.nn.functional.interpolate((x.float() + 1) / 2, size=(224, 224), mode="bicubic",
                                                         align_corners=False).clamp(0, 1)
    return lambda pred, target: model(to_input(pred), to_input(target.to(pred.device)).expand(
        pred.shape[0], -1, -1, -1)).reshape(-1)


LOADERS: dict[str, Callable[..., Distance]] = {"lpips": load_lpips, "dreamsim": load_dreamsim}


def available_distances(names=PERCEPTUAL) -> tuple[dict[str, Distance], dict[str, str]]:
    """The distances among ``names`` whose files are here, and for each of the others why it is skipped."""
    distances, skipped = {}, {}
    for name in names:
        try:
            distances[name] = LOADERS[name]()
        except (FileNotFoundError, ImportError) as e:
            skipped[name] = str(e)
    return distances, skipped
