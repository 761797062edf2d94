"""Evaluation metrics: absolute position error (APE), match rate, time under thresholds, NEES.

Pure functions on arrays, no ROS and no localizer: the evaluation, the benchmark suite and the
covariance calibration all use these.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
import math
from typing import Sequence

import numpy as np

#: The paper's match threshold (m).
MATCH_THRESHOLD_M = 10.0
#: Error thresholds for the share of time under them (m).
TIME_UNDER_THRESHOLDS_M = (2.0, 5.0, 10.0)
#: 95 % quantile of the chi-square distribution with 2 degrees of freedom (-2 ln 0.05): a
#: consistent 2-D estimate has its NEES below this 95 % of the time.
CHI2_2DOF_95 = 5.991


@dataclass(frozen=True)
class ErrorStats:
    """APE statistics of one estimate over one sequence.

    ``match_rate`` counts frames without an estimate (gated, dropped) as misses, so it is over
    ``frames``; ``mean_m``/``std_m``/``median_m``/``max_m`` and the ``under_*`` shares are over
    the frames that have an estimate (for the filtered pose and VIO: every frame, so they are
    shares of time: frames come at a fixed rate).
    """

    frames: int
    estimates: int
    mean_m: float
    std_m: float
    median_m: float
    match_rate: float
    max_m: float = float('nan')
    under_2m: float = float('nan')
    under_5m: float = float('nan')
    under_10m: float = float('nan')

    def to_dict(self) -> dict[str, float | int | None]:
        """JSON-friendly dict (NaN becomes None)."""
        return {k: (None if isinstance(v, float) and math.isnan(v) else v)
                for k, v in asdict(self).items()}


def share_under(errors: np.ndarray, threshold_m: float) -> float:
    """Share of ``errors`` (m, ``(N,)``) strictly below ``threshold_m``; NaN when empty."""
    errors = np.asarray(errors, dtype=float)
    return float((errors < threshold_m).mean()) if errors.size else float('nan')


def error_stats(errors: Sequence[float | None], threshold_m: float = MATCH_THRESHOLD_M
                ) -> ErrorStats:
    """Statistics of per-frame errors (metres; ``None`` = no estimate for that frame)."""
    present = np.array([e for e in errors if e is not None], dtype=float)
    frames = len(errors)
    if present.size == 0:
        nan = float('nan')
        return ErrorStats(frames, 0, nan, nan, nan, 0.0)
    under = [share_under(present, t) for t in TIME_UNDER_THRESHOLDS_M]
    return ErrorStats(frames, int(present.size), float(present.mean()), float(present.std()),
                      float(np.median(present)),
                      float((present < threshold_m).sum() / frames) if frames else 0.0,
                      float(present.max()), *under)


def nees_2d(errors_xy: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared of 2-D position estimates.

    Args:
        errors_xy: ``(N, 2)`` estimate minus ground truth, x and y (m, any common frame).
        covariances: ``(N, 2, 2)`` the estimates' x/y covariances (m^2), same frame.

    Returns:
        ``(N,)`` ``e^T C^-1 e`` (dimensionless; chi-square with 2 DoF when the covariance is
        right: mean 2). NaN where a covariance is not finite or not positive definite.
    """
    e = np.asarray(errors_xy, dtype=float).reshape(-1, 2)
    c = np.asarray(covariances, dtype=float).reshape(-1, 2, 2)
    if len(e) != len(c):
        raise ValueError(f'{len(e)} errors but {len(c)} covariances')
    out = np.full(len(e), np.nan)
    a, b, d = c[:, 0, 0], 0.5 * (c[:, 0, 1] + c[:, 1, 0]), c[:, 1, 1]
    det = a * d - b * b
    ok = np.isfinite(c).all(axis=(1, 2)) & np.isfinite(e).all(axis=1) & (a > 0) & (det > 0)
    x, y = e[ok, 0], e[ok, 1]
    out[ok] = (d[ok] * x * x - 2.0 * b[ok] * x * y + a[ok] * y * y) / det[ok]
    return out


@dataclass(frozen=True)
class NeesStats:
    """NEES of one estimate over one sequence.

    ``nees_mean`` is 2 for a consistent 2-D estimate (above: overconfident, below: too
    cautious); ``inside_95`` the share of estimates with NEES below :data:`CHI2_2DOF_95`
    (0.95 when consistent); ``count`` the estimates with a usable covariance.
    """

    count: int
    nees_mean: float
    nees_median: float
    inside_95: float

    def to_dict(self) -> dict[str, float | int | None]:
        """JSON-friendly dict (NaN becomes None)."""
        return {k: (None if isinstance(v, float) and math.isnan(v) else v)
                for k, v in asdict(self).items()}


def nees_stats(nees: Sequence[float] | np.ndarray) -> NeesStats:
    """Mean, median and share inside the 95 % bound of NEES values (NaNs are skipped)."""
    values = np.asarray(nees, dtype=float)
    values = values[np.isfinite(values)]
    if values.size == 0:
        nan = float('nan')
        return NeesStats(0, nan, nan, nan)
    return NeesStats(int(values.size), float(values.mean()), float(np.median(values)),
                     float((values < CHI2_2DOF_95).mean()))


def sigma_radius(covariances: np.ndarray, k: float = 2.0) -> np.ndarray:
    """``(N,)`` ``k`` times the largest standard deviation of ``(N, 2, 2)`` covariances (m): the
    semi-major axis of the ``k``-sigma ellipse (NaN where a covariance is not finite)."""
    c = np.asarray(covariances, dtype=float).reshape(-1, 2, 2)
    out = np.full(len(c), np.nan)
    ok = np.isfinite(c).all(axis=(1, 2))
    if ok.any():
        sym = 0.5 * (c[ok] + np.transpose(c[ok], (0, 2, 1)))
        out[ok] = k * np.sqrt(np.clip(np.linalg.eigvalsh(sym)[:, -1], 0.0, None))
    return out
