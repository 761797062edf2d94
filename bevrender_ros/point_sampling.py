"""Sampling a raster at scattered points: :func:`remap_points`, for the simulator's renderer
and terrain and for the node's DEM (:mod:`bevrender_ros.terrain`)."""

from __future__ import annotations

import cv2
import numpy as np


def remap_points(src: np.ndarray, u: np.ndarray, v: np.ndarray,
                 interpolation: int = cv2.INTER_LINEAR,
                 border: int = cv2.BORDER_REPLICATE, cols: int = 1024,
                 border_value: float = 0.0) -> np.ndarray:
    """``cv2.remap`` at ``N`` scattered pixel coordinates: ``(N,)`` or ``(N, C)`` samples.

    OpenCV limits map sizes to 32767 rows, so the points are laid out ``cols`` per row (pass
    the image width for whole image rows: no padding copy). ``border_value``: what
    ``cv2.BORDER_CONSTANT`` fills outside ``src`` with.
    """
    u = np.asarray(u, np.float32).reshape(-1)
    v = np.asarray(v, np.float32).reshape(-1)
    n = u.shape[0]
    cols = cols if n > cols else max(n, 1)
    rows = -(-n // cols)
    pad = rows * cols - n
    if pad:
        u = np.concatenate([u, np.zeros(pad, np.float32)])
        v = np.concatenate([v, np.zeros(pad, np.float32)])
    out = cv2.remap(src, u.reshape(rows, cols), v.reshape(rows, cols), interpolation,
                    borderMode=border, borderValue=border_value)
    channels = out.shape[2:] if out.ndim == 3 else ()
    return out.reshape((rows * cols,) + channels)[:n]
