"""LPIPS (Zhang et al., 2018), AlexNet variant v0.1: the perceptual distance the official NWM code uses
for planning costs and evaluation (``lpips.LPIPS(net='alex')``), re-written here without torchvision.

d(x, y) = sum over the 5 AlexNet ReLU taps l of mean over (h, w) of  w_l · (x̂_l - ŷ_l)²,
where x̂_l is the tap's feature map normalised to unit length along channels and w_l the learned
non-negative 1x1 weights. Inputs are [-1, 1] images (N, 3, H, W), as ``lpips`` takes them by default.

Weights. One file, ``checkpoints/lpips/alexnet_lpips.pt`` by default: a plain state dict with
torchvision's AlexNet ``features.{0,3,6,8,10}.{weight,bias}`` and the lpips package's
``lin{0..4}.model.1.weight`` (1, C, 1, 1). Nothing is downloaded. To build it where the two upstream
files can be had (both are plain tensor dicts):
  1. torchvision's ImageNet AlexNet weights, ``alexnet-owt-7be5be79.pth`` (``torchvision.models.alexnet(
     weights="IMAGENET1K_V1")`` caches it under ``~/.cache/torch/hub/checkpoints/``);
  2. the lpips package's linear layers, ``lpips/weights/v0.1/alex.pth`` inside the installed package
     (``pip download lpips``; the wheel carries it);
  3. ``python -c "from nwm.metrics.lpips import build_lpips_weights; build_lpips_weights(
     'alexnet-owt-7be5be79.pth', 'alex.pth')"``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import torch
from torch import nn

from nwm.checkpoints import SHIPPED_DIR, atomic_torch_save, load_checkpoint, load_into

DEFAULT_WEIGHTS = SHIPPED_DIR / "lpips" / "alexnet_lpips.pt"
TAP_CHANNELS = (64, 192, 384, 256, 256)
TAP_INDICES = (1, 4, 7, 9, 11)  # the ReLUs of ``features`` after which lpips reads activations
MIN_SIDE = 31  # smaller images vanish in AlexNet's second max-pool
_SHIFT = (-0.030, -0.088, -0.188)  # lpips ScalingLayer: [-1, 1] input -> ImageNet-normalised
_SCALE = (0.458, 0.448, 0.450)
_EPS = 1e-10  # lpips.normalize_tensor


class LPIPSWeightsMissing(FileNotFoundError):
    """The LPIPS weights file is not where it was looked for; the message says how to make it."""


def lpips_available(weights_path: str | Path = DEFAULT_WEIGHTS) -> bool:
    """Whether an LPIPS weights file is present (LPIPS-based metrics are skipped when it is not)."""
    return Path(weights_path).is_file()


def _alexnet_features() -> nn.Sequential:
    # torchvision's AlexNet ``features`` up to the last ReLU (the final max-pool feeds no tap).
    return nn.Sequential(
        nn.Conv2d(3, 64, kernel_size=11, stride=4, padding=2), nn.ReLU(inplace=True),
        nn.MaxPool2d(kernel_size=3, stride=2),
        nn.Conv2d(64, 192, kernel_size=5, padding=2), nn.ReLU(inplace=True),
        nn.MaxPool2d(kernel_size=3, stride=2),
        nn.Conv2d(192, 384, kernel_size=3, padding=1), nn.ReLU(inplace=True),
        nn.Conv2d(384, 256, kernel_size=3, padding=1), nn.ReLU(inplace=True),
        nn.Conv2d(256, 256, kernel_size=3, padding=1), nn.ReLU(inplace=True),
    )


class _LinearHead(nn.Module):
    """lpips' NetLinLayer: ``model`` = (Dropout, 1x1 conv C -> 1 without bias). Dropout does nothing in
    evaluation; an Identity keeps its slot so the weight's key stays ``model.1.weight``."""

    def __init__(self, channels: int):
        super().__init__()
        self.model = nn.Sequential(nn.Identity(), nn.Conv2d(channels, 1, kernel_size=1, bias=False))

    def forward(self, x):
        return self.model(x)


def _unit_normalise(features: torch.Tensor) -> torch.Tensor:
    # (N, C, h, w): each spatial feature vector scaled to unit length along C.
    return features / (features.pow(2).sum(dim=1, keepdim=True).sqrt() + _EPS)


class LPIPS(nn.Module):
    """LPIPS-Alex distance: ``lpips(pred, target) -> (N,)``, images (N, 3, H, W) in [-1, 1].

    ``target`` may also be a single image (1, 3, H, W), compared with every ``pred`` (its features are
    computed once: the planner's N candidates against one goal). ``weights`` is a path to the combined
    state dict (see the module docstring) or the state dict itself; keys and shapes must match exactly.
    The module is frozen and in eval mode; gradients still flow to the inputs.
    """

    def __init__(self, weights: str | Path | Mapping[str, torch.Tensor] = DEFAULT_WEIGHTS):
        super().__init__()
        self.features = _alexnet_features()
        for i, channels in enumerate(TAP_CHANNELS):
            self.add_module(f"lin{i}", _LinearHead(channels))
        # Fixed constants, not weights: non-persistent, so the weights file holds only learned tensors.
        self.register_buffer("shift", torch.tensor(_SHIFT).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("scale", torch.tensor(_SCALE).view(1, 3, 1, 1), persistent=False)
        load_into(self, _read_weights(weights), what="LPIPS-Alex network")
        self.eval().requires_grad_(False)

    def taps(self, images: torch.Tensor) -> list[torch.Tensor]:
        """Unit-normalised activations after the 5 ReLUs: [(N, C_l, h_l, w_l)] for l = 0..4."""
        x = (images - self.shift) / self.scale
        out = []
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in TAP_INDICES:
                out.append(_unit_normalise(x))
        return out

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        _check_images(pred, target)
        pred_taps, target_taps = self.taps(pred.float()), self.taps(target.float())
        distance = 0
        for i, (p, t) in enumerate(zip(pred_taps, target_taps)):
            distance = distance + getattr(self, f"lin{i}")((p - t).pow(2)).mean(dim=(1, 2, 3))
        return distance


def _check_images(pred: torch.Tensor, target: torch.Tensor) -> None:
    if pred.ndim != 4 or pred.shape[1] != 3 or target.ndim != 4 or pred.shape[1:] != target.shape[1:] \
            or target.shape[0] not in (1, pred.shape[0]):
        raise ValueError("LPIPS expects image batches (N, 3, H, W) and (N or 1, 3, H, W) of the same size, "
                         f"got {tuple(pred.shape)} and {tuple(target.shape)}")
    if min(pred.shape[-2:]) < MIN_SIDE:
        raise ValueError(f"LPIPS-Alex needs images of at least {MIN_SIDE}x{MIN_SIDE} pixels, "
                         f"got {pred.shape[-2]}x{pred.shape[-1]}; upsample them first")


def _read_weights(weights) -> Mapping[str, torch.Tensor]:
    if isinstance(weights, Mapping):
        return weights
    path = Path(weights)
    if not path.is_file():
        raise LPIPSWeightsMissing(
            f"LPIPS weights not found at {path}. Place the combined AlexNet + lpips v0.1 state dict there "
            "(build it from torchvision's alexnet-owt-7be5be79.pth and the lpips package's "
            "weights/v0.1/alex.pth with nwm.metrics.lpips.build_lpips_weights), or pass its path.")
    return load_checkpoint(path)


def build_lpips_weights(alexnet_path: str | Path, lpips_lin_path: str | Path,
                        out_path: str | Path = DEFAULT_WEIGHTS) -> Path:
    """Combine torchvision's AlexNet weights and lpips' ``v0.1/alex.pth`` into our weights file.

    Keeps AlexNet's ``features.*`` (its classifier is not used) and all ``lin*`` keys, checks them
    against the network key for key and shape, and writes ``out_path`` atomically. Returns the path.
    """
    alexnet = load_checkpoint(alexnet_path)
    lins = load_checkpoint(lpips_lin_path)
    combined = {k: v for k, v in alexnet.items() if k.startswith("features.")}
    combined.update({k: v for k, v in lins.items() if k.startswith("lin")})
    network = LPIPS(combined)  # raises a key-by-key report if either file is not what it should be
    atomic_torch_save(network.state_dict(), out_path)
    return Path(out_path)
