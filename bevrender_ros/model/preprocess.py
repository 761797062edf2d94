"""Network input: per-view resize and the one place that defines the input normalisation.

The network takes ``(B, V, 3, H, W)`` float images, RGB, ``(x / 255 - mean) / std`` with the
ImageNet statistics below, each view resized to the configured input size (224 x 224 at paper
settings) with ``cv2.INTER_AREA``. The cameras' intrinsics are scaled to the same size
(:meth:`PinholeCamera.scaled`), so the resize may change the aspect ratio.
"""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np
import torch

IMAGENET_MEAN = (0.485, 0.456, 0.406)
"""Per-channel mean (RGB, for images scaled to [0, 1])."""
IMAGENET_STD = (0.229, 0.224, 0.225)
"""Per-channel standard deviation (RGB, for images scaled to [0, 1])."""


def normalisation_dict() -> dict[str, object]:
    """Return the normalisation as plain data (for model metadata)."""
    return {'channel_order': 'RGB', 'scale': 1.0 / 255.0, 'mean': list(IMAGENET_MEAN),
            'std': list(IMAGENET_STD), 'resize': 'cv2.INTER_AREA'}


def normalize_tensor(images: torch.Tensor) -> torch.Tensor:
    """``(..., 3, H, W)`` uint8 RGB (or float in [0, 255]) -> normalised float32, same shape."""
    if images.shape[-3] != 3:
        raise ValueError(f'expected 3 channels in dim -3, got shape {tuple(images.shape)}')
    mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32, device=images.device)
    std = torch.tensor(IMAGENET_STD, dtype=torch.float32, device=images.device)
    x = images.to(torch.float32) / 255.0
    return (x - mean[:, None, None]) / std[:, None, None]


def resize_view(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Resize one ``(h, w, 3)`` uint8 RGB image to ``(height, width, 3)`` with INTER_AREA."""
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f'expected an (h, w, 3) uint8 RGB image, got {image.dtype} '
                         f'{image.shape}')
    if image.shape[:2] == (height, width):
        return image
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)


def prepare_images(images: Sequence[np.ndarray], width: int = 224, height: int = 224,
                   num_views: int | None = 3) -> torch.Tensor:
    """Turn the rig's RGB uint8 camera images into one network input.

    Args:
        images: one ``(h, w, 3)`` uint8 RGB image per camera, in calibration order.
        width, height: network input size per view (pixels).
        num_views: expected number of images (None: any).

    Returns:
        ``(1, V, 3, height, width)`` float32, normalised with :data:`IMAGENET_MEAN` / ``STD``.
    """
    if num_views is not None and len(images) != num_views:
        raise ValueError(f'expected {num_views} camera images, got {len(images)}')
    if not images:
        raise ValueError('no camera images')
    stack = np.stack([resize_view(img, width, height) for img in images])    # (V, H, W, 3)
    return normalize_tensor(torch.from_numpy(stack).permute(0, 3, 1, 2)).unsqueeze(0)
