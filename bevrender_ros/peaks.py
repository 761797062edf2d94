"""Peak analysis of an NCC surface: integer and sub-pixel peak, sharpness, second peak.

Surfaces are ``(H, W)`` float32 indexed ``(row, col)``; ``-inf`` marks placements that do not
exist (off the map). Offsets are in surface cells (search pixels).
"""

from __future__ import annotations

import math

import numpy as np

# Least-squares quadratic f = a + b x + c y + d x^2 + e x y + g y^2 on the 3x3 grid.
_GRID = np.array([(x, y) for y in (-1, 0, 1) for x in (-1, 0, 1)], float)
_DESIGN_PINV = np.linalg.pinv(np.column_stack([
    np.ones(9), _GRID[:, 0], _GRID[:, 1], _GRID[:, 0] ** 2, _GRID[:, 0] * _GRID[:, 1],
    _GRID[:, 1] ** 2]))


def integer_peak(surface: np.ndarray) -> tuple[int, int, float]:
    """Row, column and value of the surface's maximum (the first one on ties)."""
    idx = int(np.argmax(surface))
    iy, ix = divmod(idx, surface.shape[1])
    return iy, ix, float(surface[iy, ix])


def sidelobes(surface: np.ndarray, iy: int, ix: int, excl: int, all_finite: bool
              ) -> tuple[float, float]:
    """Peak-to-sidelobe ratio and the best score outside the square around the peak.

    Args:
        surface: ``(H, W)`` NCC surface.
        iy, ix: the peak cell.
        excl: half-side (cells) of the square around the peak left out of both statistics.
        all_finite: whether every cell is finite (faster path).

    Returns:
        ``(psr, second)``: ``(peak - mean) / std`` of the cells outside the square (nan with
        fewer than two of them, inf for a constant sidelobe) and their maximum (``-inf`` when
        there is none).
    """
    h, w = surface.shape
    y0, y1 = max(0, iy - excl), min(h, iy + excl + 1)
    x0, x1 = max(0, ix - excl), min(w, ix + excl + 1)
    win = surface[y0:y1, x0:x1]
    if all_finite:
        flat = surface.reshape(-1)
        wv = win.astype(np.float64)
        n = flat.size - win.size
        s1 = float(flat.sum(dtype=np.float64)) - float(wv.sum())
        s2 = float(np.dot(flat, flat)) - float(np.sum(wv * wv))
    else:
        fin = np.isfinite(surface)
        vals = np.where(fin, surface, np.float32(0.0)).reshape(-1)
        wfin = fin[y0:y1, x0:x1]
        wv = np.where(wfin, win, 0.0).astype(np.float64)
        n = int(np.count_nonzero(fin)) - int(np.count_nonzero(wfin))
        s1 = float(vals.sum(dtype=np.float64)) - float(wv.sum())
        s2 = float(np.dot(vals, vals)) - float(np.sum(wv * wv))
    # Best score outside the window, from the four slabs around it (no copy of the surface).
    parts = [surface[:y0], surface[y1:], surface[y0:y1, :x0], surface[y0:y1, x1:]]
    second = max((float(p.max()) for p in parts if p.size), default=-math.inf)
    if n < 2:
        return math.nan, second
    mean = s1 / n
    std = math.sqrt(max(s2 / n - mean * mean, 0.0))
    peak = float(surface[iy, ix])
    return ((peak - mean) / std if std > 0 else math.inf), second


def peak_ratio(score: float, second: float) -> float:
    """Peak / best score outside the exclusion square; inf when that is <= 0."""
    return score / second if second > 0 else math.inf


def parabola_offset(fm: float, f0: float, fp: float) -> float:
    """Vertex offset of the parabola through (-1, fm), (0, f0), (1, fp), clipped to +-0.5;
    0 when it is not a maximum."""
    den = fm - 2.0 * f0 + fp
    if den >= 0:
        return 0.0
    return float(np.clip(0.5 * (fm - fp) / den, -0.5, 0.5))


def subpixel_peak(surface: np.ndarray, iy: int, ix: int) -> tuple[float, float] | None:
    """Sub-pixel ``(dx, dy)`` (cells) of the peak; ``None`` when it lies on the border.

    Least-squares quadratic on the 3x3 neighbourhood when that is a clean 2D maximum, else
    1D parabolas through the centre row and column. Next to excluded (``-inf``) placements the
    offset along that axis stays 0: the map has no data beyond, so the integer peak is the best
    estimate there.
    """
    h, w = surface.shape
    if not (0 < iy < h - 1 and 0 < ix < w - 1):
        return None
    nb = surface[iy - 1:iy + 2, ix - 1:ix + 2].astype(np.float64)
    if np.isfinite(nb).all():
        _, b, c, d, e, g = _DESIGN_PINV @ nb.reshape(-1)
        hess = np.array([[2 * d, e], [e, 2 * g]])
        if hess[0, 0] < 0 and np.linalg.det(hess) > 0:
            dx, dy = np.linalg.solve(hess, [-b, -c])
            if abs(dx) <= 1.0 and abs(dy) <= 1.0:
                return float(dx), float(dy)
    row, col = nb[1], nb[:, 1]
    dx = parabola_offset(*row) if np.isfinite(row).all() else 0.0
    dy = parabola_offset(*col) if np.isfinite(col).all() else 0.0
    return dx, dy


def yaw_refinement(yaw_scores: list[float], offsets_rad: np.ndarray, step_rad: float,
                   best_dyaw: float, temperature: float) -> tuple[float, float]:
    """Sub-step heading and its standard deviation from the yaw candidates' peak scores.

    Args:
        yaw_scores: peak NCC of each candidate (``-inf`` for none), in ``offsets_rad`` order.
        offsets_rad: ``(K,)`` candidate heading offsets (rad), ascending.
        step_rad: their spacing (rad).
        best_dyaw: the best candidate's offset (rad).
        temperature: softmax temperature (NCC units).

    Returns:
        ``(dyaw, sigma)`` in rad: parabola vertex around the best candidate, and the second
        moment of ``softmax(scores / temperature)`` about it, floored at a uniform step's.
    """
    dyaw = best_dyaw
    i = int(np.argmax(yaw_scores))
    if 0 < i < len(yaw_scores) - 1 and all(map(math.isfinite, yaw_scores[i - 1:i + 2])):
        dyaw += step_rad * parabola_offset(*yaw_scores[i - 1:i + 2])
    scores = np.asarray(yaw_scores, float)
    w = np.exp(np.where(np.isfinite(scores), scores - scores.max(), -np.inf) / temperature)
    var = float(np.sum(w * (offsets_rad - dyaw) ** 2) / np.sum(w))
    return dyaw, math.sqrt(max(var, step_rad * step_rad / 12.0))


__all__ = ['integer_peak', 'parabola_offset', 'peak_ratio', 'sidelobes', 'subpixel_peak',
           'yaw_refinement']
