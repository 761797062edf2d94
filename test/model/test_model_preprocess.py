"""The network input helper: per-view INTER_AREA resize and the ImageNet normalisation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from bevrender_ros.model import IMAGENET_MEAN, IMAGENET_STD, normalize_tensor, prepare_images


def test_prepare_images_resizes_and_normalises() -> None:
    rng = np.random.default_rng(0)
    views = [rng.integers(0, 256, (400, 640, 3), dtype=np.uint8) for _ in range(3)]
    x = prepare_images(views)
    assert x.shape == (1, 3, 3, 224, 224) and x.dtype == torch.float32
    expected = cv2.resize(views[1], (224, 224), interpolation=cv2.INTER_AREA)
    back = x[0, 1].permute(1, 2, 0).numpy() * np.array(IMAGENET_STD) + np.array(IMAGENET_MEAN)
    assert np.allclose(back * 255.0, expected, atol=1e-3)


def test_normalisation_constants() -> None:
    white = torch.full((1, 3, 2, 2), 255, dtype=torch.uint8)
    out = normalize_tensor(white)
    for c in range(3):
        assert float(out[0, c, 0, 0]) == pytest.approx((1.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c])


def test_prepare_images_rejects_bad_input() -> None:
    good = np.zeros((40, 60, 3), np.uint8)
    with pytest.raises(ValueError, match='expected 3 camera images'):
        prepare_images([good, good])
    with pytest.raises(ValueError, match='uint8'):
        prepare_images([good, good, good.astype(np.float32)])
    with pytest.raises(ValueError, match='uint8'):
        prepare_images([good, good, good[..., :1]])
    assert prepare_images([good, good], 32, 16, num_views=None).shape == (1, 2, 3, 16, 32)
