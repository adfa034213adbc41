"""FID (Heusel et al., 2017) as the official NWM evaluation computes it, re-written without torchvision.

The official code uses ``torcheval.metrics.FrechetInceptionDistance``: torchvision's Inception v3 with its
ImageNet weights (``IMAGENET1K_V1``, so ``transform_input`` on), the classifier replaced by the identity,
images in [0, 1] resized bilinearly to 299x299, the 2048 pooled features of the ground truth ("real") and
of the predictions ("fake") accumulated over a whole split, unbiased covariances, and

    FID = |mu_r - mu_f|^2 + tr(S_r) + tr(S_f) - 2 sum_i sqrt(lambda_i(S_r S_f)).

Weights. torchvision's file ``inception_v3_google-0cc3c7bd.pth`` (what ``inception_v3(weights="DEFAULT")``
caches under ``~/.cache/torch/hub/checkpoints/``), copied to ``checkpoints/fid/`` (or passed as a path):
a plain state dict; its ``AuxLogits.*`` and ``fc.*`` entries are not needed and are ignored. Nothing is
downloaded; without the file, FID is skipped with that sentence.
"""
from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from nwm.checkpoints import SHIPPED_DIR, load_checkpoint, load_into

DEFAULT_WEIGHTS = SHIPPED_DIR / "fid" / "inception_v3_google-0cc3c7bd.pth"
FEATURES = 2048
INPUT_SIZE = 299
UNUSED_PREFIXES = ("AuxLogits.", "fc.")  # the auxiliary classifier and the classifier: not features
# transform_input: torchvision's weights expect ImageNet-normalised input; it maps [0, 1] images so
_TRANSFORM_SCALE = (0.229 / 0.5, 0.224 / 0.5, 0.225 / 0.5)
_TRANSFORM_SHIFT = ((0.485 - 0.5) / 0.5, (0.456 - 0.5) / 0.5, (0.406 - 0.5) / 0.5)


class FIDWeightsMissing(FileNotFoundError):
    """The Inception weights are not where they were looked for; the message says what to put there."""


class BasicConv2d(nn.Module):
    """Convolution without bias, batch norm (eps 0.001), ReLU."""

    def __init__(self, c_in: int, c_out: int, kernel_size, stride=1, padding=0):
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, kernel_size, stride=stride, padding=padding, bias=False)
        self.bn = nn.BatchNorm2d(c_out, eps=0.001)

    def forward(self, x):
        return F.relu(self.bn(self.conv(x)))


def _avg_pool(x):
    return F.avg_pool2d(x, kernel_size=3, stride=1, padding=1)


class InceptionA(nn.Module):
    def __init__(self, c_in: int, pool_features: int):
        super().__init__()
        self.branch1x1 = BasicConv2d(c_in, 64, 1)
        self.branch5x5_1 = BasicConv2d(c_in, 48, 1)
        self.branch5x5_2 = BasicConv2d(48, 64, 5, padding=2)
        self.branch3x3dbl_1 = BasicConv2d(c_in, 64, 1)
        self.branch3x3dbl_2 = BasicConv2d(64, 96, 3, padding=1)
        self.branch3x3dbl_3 = BasicConv2d(96, 96, 3, padding=1)
        self.branch_pool = BasicConv2d(c_in, pool_features, 1)

    def forward(self, x):  # -> 64 + 64 + 96 + pool_features channels
        return torch.cat([self.branch1x1(x), self.branch5x5_2(self.branch5x5_1(x)),
                          self.branch3x3dbl_3(self.branch3x3dbl_2(self.branch3x3dbl_1(x))),
                          self.branch_pool(_avg_pool(x))], 1)


class InceptionB(nn.Module):
    def __init__(self, c_in: int):
        super().__init__()
        self.branch3x3 = BasicConv2d(c_in, 384, 3, stride=2)
        self.branch3x3dbl_1 = BasicConv2d(c_in, 64, 1)
        self.branch3x3dbl_2 = BasicConv2d(64, 96, 3, padding=1)
        self.branch3x3dbl_3 = BasicConv2d(96, 96, 3, stride=2)

    def forward(self, x):  # halves the grid; -> 384 + 96 + c_in channels
        return torch.cat([self.branch3x3(x), self.branch3x3dbl_3(self.branch3x3dbl_2(self.branch3x3dbl_1(x))),
                          F.max_pool2d(x, kernel_size=3, stride=2)], 1)


class InceptionC(nn.Module):
    def __init__(self, c_in: int, c7: int):
        super().__init__()
        self.branch1x1 = BasicConv2d(c_in, 192, 1)
        self.branch7x7_1 = BasicConv2d(c_in, c7, 1)
        self.branch7x7_2 = BasicConv2d(c7, c7, (1, 7), padding=(0, 3))
        self.branch7x7_3 = BasicConv2d(c7, 192, (7, 1), padding=(3, 0))
        self.branch7x7dbl_1 = BasicConv2d(c_in, c7, 1)
        self.branch7x7dbl_2 = BasicConv2d(c7, c7, (7, 1), padding=(3, 0))
        self.branch7x7dbl_3 = BasicConv2d(c7, c7, (1, 7), padding=(0, 3))
        self.branch7x7dbl_4 = BasicConv2d(c7, c7, (7, 1), padding=(3, 0))
        self.branch7x7dbl_5 = BasicConv2d(c7, 192, (1, 7), padding=(0, 3))
        self.branch_pool = BasicConv2d(c_in, 192, 1)

    def forward(self, x):  # -> 768 channels
        dbl = x
        for i in range(1, 6):
            dbl = getattr(self, f"branch7x7dbl_{i}")(dbl)
        return torch.cat([self.branch1x1(x), self.branch7x7_3(self.branch7x7_2(self.branch7x7_1(x))), dbl,
                          self.branch_pool(_avg_pool(x))], 1)


class InceptionD(nn.Module):
    def __init__(self, c_in: int):
        super().__init__()
        self.branch3x3_1 = BasicConv2d(c_in, 192, 1)
        self.branch3x3_2 = BasicConv2d(192, 320, 3, stride=2)
        self.branch7x7x3_1 = BasicConv2d(c_in, 192, 1)
        self.branch7x7x3_2 = BasicConv2d(192, 192, (1, 7), padding=(0, 3))
        self.branch7x7x3_3 = BasicConv2d(192, 192, (7, 1), padding=(3, 0))
        self.branch7x7x3_4 = BasicConv2d(192, 192, 3, stride=2)

    def forward(self, x):  # halves the grid; -> 320 + 192 + c_in channels
        b7 = self.branch7x7x3_4(self.branch7x7x3_3(self.branch7x7x3_2(self.branch7x7x3_1(x))))
        return torch.cat([self.branch3x3_2(self.branch3x3_1(x)), b7, F.max_pool2d(x, kernel_size=3, stride=2)], 1)


class InceptionE(nn.Module):
    def __init__(self, c_in: int):
        super().__init__()
        self.branch1x1 = BasicConv2d(c_in, 320, 1)
        self.branch3x3_1 = BasicConv2d(c_in, 384, 1)
        self.branch3x3_2a = BasicConv2d(384, 384, (1, 3), padding=(0, 1))
        self.branch3x3_2b = BasicConv2d(384, 384, (3, 1), padding=(1, 0))
        self.branch3x3dbl_1 = BasicConv2d(c_in, 448, 1)
        self.branch3x3dbl_2 = BasicConv2d(448, 384, 3, padding=1)
        self.branch3x3dbl_3a = BasicConv2d(384, 384, (1, 3), padding=(0, 1))
        self.branch3x3dbl_3b = BasicConv2d(384, 384, (3, 1), padding=(1, 0))
        self.branch_pool = BasicConv2d(c_in, 192, 1)

    def forward(self, x):  # -> 320 + 768 + 768 + 192 = 2048 channels
        b3 = self.branch3x3_1(x)
        dbl = self.branch3x3dbl_2(self.branch3x3dbl_1(x))
        return torch.cat([self.branch1x1(x), self.branch3x3_2a(b3), self.branch3x3_2b(b3),
                          self.branch3x3dbl_3a(dbl), self.branch3x3dbl_3b(dbl), self.branch_pool(_avg_pool(x))], 1)


class InceptionFeatures(nn.Module):
    """torchvision's Inception v3 up to its 2048 pooled features (eval mode: no auxiliary head, no dropout).

    ``forward`` takes [-1, 1] images (N, 3, H, W) of any size and returns (N, 2048)."""

    def __init__(self, weights=DEFAULT_WEIGHTS):
        super().__init__()
        self.Conv2d_1a_3x3 = BasicConv2d(3, 32, 3, stride=2)
        self.Conv2d_2a_3x3 = BasicConv2d(32, 32, 3)
        self.Conv2d_2b_3x3 = BasicConv2d(32, 64, 3, padding=1)
        self.Conv2d_3b_1x1 = BasicConv2d(64, 80, 1)
        self.Conv2d_4a_3x3 = BasicConv2d(80, 192, 3)
        self.Mixed_5b, self.Mixed_5c, self.Mixed_5d = InceptionA(192, 32), InceptionA(256, 64), InceptionA(288, 64)
        self.Mixed_6a = InceptionB(288)
        self.Mixed_6b, self.Mixed_6c = InceptionC(768, 128), InceptionC(768, 160)
        self.Mixed_6d, self.Mixed_6e = InceptionC(768, 160), InceptionC(768, 192)
        self.Mixed_7a = InceptionD(768)
        self.Mixed_7b, self.Mixed_7c = InceptionE(1280), InceptionE(2048)
        self.register_buffer("scale", torch.tensor(_TRANSFORM_SCALE).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("shift", torch.tensor(_TRANSFORM_SHIFT).view(1, 3, 1, 1), persistent=False)
        if weights is not None:
            load_into(self, _read_weights(weights), what="Inception v3 (FID)")
        self.eval().requires_grad_(False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = (images.float() + 1) / 2  # [0, 1], as torcheval takes them
        x = F.interpolate(x, size=(INPUT_SIZE, INPUT_SIZE), mode="bilinear", align_corners=False)
        x = x * self.scale + self.shift  # transform_input
        x = self.Conv2d_2b_3x3(self.Conv2d_2a_3x3(self.Conv2d_1a_3x3(x)))        # (N, 64, 147, 147)
        x = F.max_pool2d(x, kernel_size=3, stride=2)                               # (N, 64, 73, 73)
        x = self.Conv2d_4a_3x3(self.Conv2d_3b_1x1(x))                              # (N, 192, 71, 71)
        x = F.max_pool2d(x, kernel_size=3, stride=2)                               # (N, 192, 35, 35)
        for name in ("5b", "5c", "5d", "6a", "6b", "6c", "6d", "6e", "7a", "7b", "7c"):
            x = getattr(self, f"Mixed_{name}")(x)                                  # ... (N, 2048, 8, 8)
        return x.mean(dim=(2, 3))                                                  # (N, 2048)


def _read_weights(weights) -> dict:
    if isinstance(weights, dict):
        state = weights
    else:
        path = Path(weights)
        if not path.is_file():
            raise FIDWeightsMissing(f"FID needs torchvision's Inception v3 ImageNet weights at {path} "
                                    "(inception_v3_google-0cc3c7bd.pth; see nwm/metrics/fid.py).")
        state = load_checkpoint(path)
    return {k: v for k, v in state.items() if not k.startswith(UNUSED_PREFIXES)}


def frechet_distance(mu1: torch.Tensor, sigma1: torch.Tensor, mu2: torch.Tensor, sigma2: torch.Tensor) -> float:
    """The Fréchet distance of two Gaussians, as torcheval computes it (eigenvalues of S1 S2)."""
    mu1, sigma1, mu2, sigma2 = (t.double() for t in (mu1, sigma1, mu2, sigma2))
    sqrt_eigenvalues = torch.linalg.eigvals(sigma1 @ sigma2).sqrt().real.sum()
    return float((mu1 - mu2).square().sum() + sigma1.trace() + sigma2.trace() - 2 * sqrt_eigenvalues)


class FeatureStats:
    """Running sums of features (N, D) for their mean and unbiased covariance."""

    def __init__(self, dim: int = FEATURES):
        self.n, self.sum, self.outer = 0, torch.zeros(dim, dtype=torch.float64), torch.zeros(dim, dim, dtype=torch.float64)

    def add(self, features: torch.Tensor) -> None:
        f = features.detach().double().cpu()
        self.n += f.shape[0]
        self.sum += f.sum(0)
        self.outer += f.T @ f

    def mean_cov(self) -> tuple[torch.Tensor, torch.Tensor]:
        mean = self.sum / self.n
        return mean, (self.outer - self.n * torch.outer(mean, mean)) / (self.n - 1)


class FID:
    """FID against the truth over a whole set, of each named set of images scored against it (e.g. the
    predictions and the reconstructions): ``add(truth, model=pred, ...)`` per batch, the truth's features
    computed once for all of them, then ``value(name)``."""

    def __init__(self, network: InceptionFeatures, names=("model",)):
        self.network, self.real = network, FeatureStats()
        self.fakes = {name: FeatureStats() for name in names}

    @torch.no_grad()
    def add(self, truth: torch.Tensor, **images: torch.Tensor) -> None:
        self.real.add(self.network(truth))
        for name, batch in images.items():
            self.fakes[name].add(self.network(batch.to(truth.device)))

    def value(self, name: str = "model") -> float | None:
        fake = self.fakes[name]
        if min(self.real.n, fake.n) < 2:
            return None
        return frechet_distance(*self.real.mean_cov(), *fake.mean_cov())


def load_fid_network(weights=None) -> InceptionFeatures:
    """The Inception feature network from ``weights`` (default ``checkpoints/fid/...``), or FIDWeightsMissing."""
    return InceptionFeatures(weights or DEFAULT_WEIGHTS)
