"""Image normalisation and resizing: the one owner of how frames become model tensors.

Conventions (docs/design.md: Images; Autoencoder and images):
- At the edges (files, web) an image is uint8 RGB of shape (H, W, 3), a numpy array.
- Inside, an image is a float32 tensor (3, H, W), or (N, 3, H, W) batched, with pixels in [-1, 1]:
  ``ToTensor`` then ``Normalize(0.5, 0.5)`` as the official code does. uint8 -> float -> uint8 is exact.
- The official transform for real data centre-crops to a 4:3 aspect ratio, then squashes the 4:3 frame
  to a square ``image_size`` (non-uniformly). The notebook's variant (for arbitrary images, and for the
  embedded world's square frames) only squashes.

Resizing uses OpenCV: INTER_AREA when shrinking (it averages, so it does not alias), INTER_LINEAR when
enlarging.
"""
from __future__ import annotations

from typing import Callable, Sequence

import cv2
import numpy as np
import torch

ASPECT_RATIO = 4 / 3  # official IMAGE_ASPECT_RATIO (width / height)


def _to_float(images: np.ndarray) -> torch.Tensor:
    # (..., H, W, 3) uint8 -> (..., 3, H, W) float32 in [-1, 1], as ToTensor + Normalize(0.5, 0.5).
    if images.dtype != np.uint8 or images.shape[-1] != 3:
        raise ValueError(f"expected uint8 RGB images (..., H, W, 3), got {images.dtype} {images.shape}")
    t = torch.from_numpy(np.ascontiguousarray(images)).movedim(-1, -3).float()
    return (t / 255.0 - 0.5) / 0.5


def _to_uint8(tensor: torch.Tensor) -> np.ndarray:
    # (..., 3, H, W) float in [-1, 1] -> (..., H, W, 3) uint8; values outside [-1, 1] are clipped.
    if tensor.shape[-3] != 3:
        raise ValueError(f"expected image tensors (..., 3, H, W), got shape {tuple(tensor.shape)}")
    t = ((tensor.detach().float().clamp(-1, 1) + 1) * 127.5).round()
    return t.to(torch.uint8).movedim(-3, -1).cpu().numpy()


def to_tensor(image: np.ndarray) -> torch.Tensor:
    """One uint8 RGB image (H, W, 3) -> float32 tensor (3, H, W) in [-1, 1]."""
    if image.ndim != 3:
        raise ValueError(f"expected one image (H, W, 3), got shape {image.shape}")
    return _to_float(image)


def images_to_tensor(images: np.ndarray | Sequence[np.ndarray]) -> torch.Tensor:
    """uint8 RGB images (N, H, W, 3) or a sequence of (H, W, 3) -> float32 tensor (N, 3, H, W)."""
    images = np.stack(images) if not isinstance(images, np.ndarray) else images
    if images.ndim != 4:
        raise ValueError(f"expected images (N, H, W, 3), got shape {images.shape}")
    return _to_float(images)


def to_uint8(tensor: torch.Tensor) -> np.ndarray:
    """One image tensor (3, H, W) in [-1, 1] -> uint8 RGB (H, W, 3); out-of-range values clipped."""
    if tensor.ndim != 3:
        raise ValueError(f"expected one image tensor (3, H, W), got shape {tuple(tensor.shape)}")
    return _to_uint8(tensor)


def tensor_to_images(tensor: torch.Tensor) -> np.ndarray:
    """Image tensors (N, 3, H, W) in [-1, 1] -> uint8 RGB (N, H, W, 3)."""
    if tensor.ndim != 4:
        raise ValueError(f"expected image tensors (N, 3, H, W), got shape {tuple(tensor.shape)}")
    return _to_uint8(tensor)


def resize(image: np.ndarray, size: int | tuple[int, int]) -> np.ndarray:
    """Resize (squash) an (H, W, 3) image to ``size`` = side of a square, or (height, width)."""
    height, width = (size, size) if isinstance(size, int) else size
    h, w = image.shape[:2]
    if (h, w) == (height, width):
        return image
    shrinking = height <= h and width <= w
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)


def center_crop_aspect(image: np.ndarray, aspect: float = ASPECT_RATIO) -> np.ndarray:
    """Centre-crop (H, W, 3) to width/height = ``aspect``: the official ``CenterCropAR``.

    If w > h the width is cropped to int(h * aspect), otherwise the height to int(w / aspect); offsets
    are rounded as torchvision's ``center_crop`` rounds them.
    """
    h, w = image.shape[:2]
    crop_h, crop_w = (h, int(h * aspect)) if w > h else (int(w / aspect), w)
    top, left = int(round((h - crop_h) / 2.0)), int(round((w - crop_w) / 2.0))
    return image[top:top + crop_h, left:left + crop_w]


def official_transform(image: np.ndarray, image_size: int = 224) -> np.ndarray:
    """The official frame preparation for real data: 4:3 centre crop, then squash to a square."""
    return resize(center_crop_aspect(image), image_size)


def notebook_transform(image: np.ndarray, image_size: int = 224) -> np.ndarray:
    """The official notebook's variant (no crop): squash to a square ``image_size``."""
    return resize(image, image_size)


FRAME_TRANSFORMS: dict[str, Callable[[np.ndarray, int], np.ndarray]] = {
    "official": official_transform,
    "resize": notebook_transform,
}


def frame_transform(name: str) -> Callable[[np.ndarray, int], np.ndarray]:
    """The uint8 -> uint8 frame preparation called ``name`` ("official" or "resize")."""
    if name not in FRAME_TRANSFORMS:
        raise ValueError(f"unknown image transform {name!r}; choose one of {sorted(FRAME_TRANSFORMS)}")
    return FRAME_TRANSFORMS[name]
