"""The paper's metrics: absolute position error (APE) and match rate (share of frames < 10 m)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
import math
from typing import Sequence

import numpy as np

#: The paper's match threshold (m).
MATCH_THRESHOLD_M = 10.0


@dataclass(frozen=True)
class ErrorStats:
    """APE statistics of one estimate over one sequence.

    ``match_rate`` counts frames without an estimate (gated, dropped) as misses, so it is over
    ``frames``; ``mean_m``/``std_m``/``median_m`` are over the frames that have an estimate.
    """

    frames: int
    estimates: int
    mean_m: float
    std_m: float
    median_m: float
    match_rate: float

    def to_dict(self) -> dict[str, float | int | None]:
        """JSON-friendly dict (NaN becomes None)."""
        return {k: (None if isinstance(v, float) and math.isnan(v) else v)
                for k, v in asdict(self).items()}


def error_stats(errors: Sequence[float | None], threshold_m: float = MATCH_THRESHOLD_M
                ) -> ErrorStats:
    """Statistics of per-frame errors (metres; ``None`` = no estimate for that frame)."""
    present = np.array([e for e in errors if e is not None], dtype=float)
    frames = len(errors)
    if present.size == 0:
        nan = float('nan')
        return ErrorStats(frames, 0, nan, nan, nan, 0.0)
    return ErrorStats(frames, int(present.size), float(present.mean()), float(present.std()),
                      float(np.median(present)),
                      float((present < threshold_m).sum() / frames) if frames else 0.0)
