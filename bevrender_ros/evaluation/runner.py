"""Replay a recording through the localizer core, offline, for several methods at once.

Each camera frame is decoded once and given to every method's own :class:`Localizer`, so the
methods see identical inputs and their timings are measured side by side.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
import time
from typing import Any, Sequence

import numpy as np
from tqdm import tqdm
import yaml

from bevrender_ros.calibration import load_cameras
from bevrender_ros.evaluation.metrics import error_stats, ErrorStats
from bevrender_ros.filtering import FilterConfig
from bevrender_ros.geometry import BevGeometry, SE2
from bevrender_ros.images import decode_any
from bevrender_ros.localizer import DEFAULT_INITIAL_SIGMAS, FrameResult, Localizer
from bevrender_ros.maps import GeoMap, load_map
from bevrender_ros.recording import read_frames, read_truth, RecordingTopics
from bevrender_ros.registration import MatcherConfig
from bevrender_ros.renderers import make_renderer, RENDERERS

#: Evaluation methods: the renderers, and VIO alone (no correction).
METHODS = (*RENDERERS, 'vio')


@dataclass(frozen=True)
class EvalSequence:
    """One evaluation sequence: a recording, its map and its camera calibration."""

    name: str
    bag: Path
    map_path: Path
    cameras_path: Path

    @staticmethod
    def from_world(world: Path) -> EvalSequence:
        """A simulated world folder (``bevrender simulate --out``).

        Raises:
            ValueError: the folder's ``world.yaml`` says the world is not complete (its
                simulation is still running or was interrupted: the bag may be cut short).
        """
        world = Path(world)
        meta = world / 'world.yaml'
        if meta.is_file():
            try:
                status = (yaml.safe_load(meta.read_text()) or {}).get('status')
            except (yaml.YAMLError, AttributeError):
                raise ValueError(f'{meta}: not a readable world description') from None
            if status != 'complete':
                raise ValueError(f'{meta}: status {status!r}, expected \'complete\' (is '
                                 'bevrender simulate still running, or was it interrupted? '
                                 'run it again)')
        return EvalSequence(world.name, world / 'bag', world / 'map.tif', world / 'cameras.yaml')


@dataclass
class FrameRecord:
    """What one method produced for one frame, with the truth it is scored against."""

    stamp_ns: int
    truth: SE2
    vio: SE2
    prior: SE2
    fix: SE2 | None
    peak: SE2 | None
    filtered: SE2
    score: float
    ms: float

    @property
    def fix_error_m(self) -> float | None:
        """APE of the published (gated) fix; None when gated."""
        return None if self.fix is None else self.fix.distance_to(self.truth)

    @property
    def peak_error_m(self) -> float | None:
        """APE of the NCC peak before gating (the paper's per-frame definition)."""
        return None if self.peak is None else self.peak.distance_to(self.truth)

    @property
    def filtered_error_m(self) -> float:
        """APE of the filtered estimate."""
        return self.filtered.distance_to(self.truth)


@dataclass
class MethodRun:
    """All frames of one method on one sequence."""

    method: str
    geometry: BevGeometry | None = None  # of the method's BEV (None for VIO alone)
    records: list[FrameRecord] = field(default_factory=list)
    examples: list[tuple[list[np.ndarray], FrameResult]] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """Per-method metrics for the table and the JSON report."""
        fixes = error_stats([r.fix_error_m for r in self.records])
        peaks = error_stats([r.peak_error_m for r in self.records])
        filtered = error_stats([r.filtered_error_m for r in self.records])
        ms = np.array([r.ms for r in self.records]) if self.records else np.array([np.nan])
        return {'frames': fixes.frames, 'fixes': fixes.estimates, 'fix': fixes.to_dict(),
                'peak': peaks.to_dict(), 'filtered': filtered.to_dict(),
                'ms_per_frame_median': float(np.median(ms)),
                'ms_per_frame_mean': float(np.mean(ms))}

    def fix_stats(self) -> ErrorStats:
        """APE statistics of the gated fixes."""
        return error_stats([r.fix_error_m for r in self.records])


def evaluate_sequence(seq: EvalSequence, methods: Sequence[str], *,
                      geometry: BevGeometry | None = None,  # of the IPM renderers
                      matcher_config: MatcherConfig | None = None,
                      filter_config: FilterConfig | None = FilterConfig(),
                      model_path: Path | None = None, max_frames: int | None = None,
                      example_every: int = 0, progress: bool = True,
                      geo_map: GeoMap | None = None) -> dict[str, MethodRun]:
    """Run the methods over one recording; returns a :class:`MethodRun` per method.

    The initial pose of every method is the ground truth at the first frame with the node's
    default uncertainty :data:`DEFAULT_INITIAL_SIGMAS`, as an operator's initial pose would be;
    afterwards only VIO and the map are used.
    """
    cameras = load_cameras(seq.cameras_path)
    geo_map = geo_map or load_map(seq.map_path)
    truth = read_truth(seq.bag)
    localizers: dict[str, Localizer] = {}
    for method in methods:
        if method == 'vio':
            continue
        renderer = make_renderer(method, cameras, model_path, geometry)
        localizers[method] = Localizer(geo_map, renderer, matcher_config, filter_config)
    runs = {m: MethodRun(m, localizers[m].geometry if m in localizers else None)
            for m in methods}
    correction: SE2 | None = None
    frames = read_frames(seq.bag, RecordingTopics.for_rig(cameras))
    bar = tqdm(frames, desc=f'evaluate {seq.name}', unit='frame', disable=not progress,
               total=max_frames)
    cov0 = np.diag(np.square(DEFAULT_INITIAL_SIGMAS))
    for i, frame in enumerate(bar):
        if max_frames is not None and i >= max_frames:
            break
        gt = truth.lookup(frame.stamp_ns)
        if gt is None:
            continue
        if correction is None:
            correction = gt @ frame.odom_pose.inverse()
            for loc in localizers.values():
                loc.set_pose(gt, frame.odom_pose, cov0)
        vio = correction @ frame.odom_pose
        t0 = time.perf_counter()
        images = [decode_any(msg) for msg in frame.images]
        decode_ms = 1e3 * (time.perf_counter() - t0)
        if 'vio' in runs:
            # VIO alone "publishes" its own pose every frame: no gate, no correction.
            runs['vio'].records.append(FrameRecord(frame.stamp_ns, gt, vio, vio, vio, vio, vio,
                                                   float('nan'), 0.0))
        for method, loc in localizers.items():
            t0 = time.perf_counter()
            result = loc.process_images(images, frame.stamp_ns, frame.odom_pose)
            ms = decode_ms + 1e3 * (time.perf_counter() - t0)
            peak = result.match.pose if result.match is not None else None
            runs[method].records.append(FrameRecord(frame.stamp_ns, gt, vio, result.prior,
                                                    result.fix, peak, result.filtered,
                                                    result.score, ms))
            if example_every and i % example_every == 0:
                runs[method].examples.append((images, result))
    return runs
