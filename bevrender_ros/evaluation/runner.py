"""Replay a recording through the localizer core, offline, for several methods at once.

Each camera frame is decoded once and given to every method's own :class:`Localizer`, so the
methods see identical inputs and their timings are measured side by side.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
import time
from typing import Any, Iterator, NamedTuple, Sequence

import numpy as np
from tqdm import tqdm

from bevrender_ros.calibration import load_cameras
from bevrender_ros.evaluation.metrics import error_stats, ErrorStats, nees_2d, nees_stats
from bevrender_ros.filtering import FilterConfig
from bevrender_ros.frames import Frame
from bevrender_ros.geometry import BevGeometry, PinholeCamera, SE2
from bevrender_ros.images import decode_any
from bevrender_ros.localizer import DEFAULT_INITIAL_SIGMAS, FrameResult, Localizer
from bevrender_ros.map_loading import load_map
from bevrender_ros.maps import GeoMap
from bevrender_ros.matcher_config import MatcherConfig
from bevrender_ros.params import NodeSettings, settings_from_values
from bevrender_ros.pipeline import build_localizer
from bevrender_ros.recording import read_frames, read_truth, RecordingTopics
from bevrender_ros.renderers import make_check_renderer, make_renderer, RENDERERS
from bevrender_ros.sync import PoseBuffer
from bevrender_ros.terrain import ElevationModel, load_elevation
from bevrender_ros.world_folder import WorldFolder

#: Evaluation methods: the renderers, and VIO alone (no correction).
METHODS = (*RENDERERS, 'vio')


#: The node parameters that name a sequence's files (:meth:`EvalSequence.file_values`).
FILE_PARAMETERS = ('map_path', 'cameras_file', 'dem_path')


@dataclass(frozen=True)
class EvalSequence:
    """One evaluation sequence: a recording, its map, its camera calibration and its DEM
    (None: the renderers project onto the plane of ``base_link``)."""

    name: str
    bag: Path
    map_path: Path
    cameras_path: Path
    dem_path: Path | None = None

    @staticmethod
    def from_world(world: Path) -> EvalSequence:
        """A simulated world folder (``bevrender simulate --out``).

        Raises:
            WorldError: the folder's ``world.yaml`` is unreadable, or says the world is not
                complete (its simulation is still running or was interrupted: the bag may be
                cut short); a ``ValueError``.
        """
        folder = WorldFolder(world)
        folder.check_complete()
        dem = folder.dem_path if folder.dem_path.is_file() else None
        return EvalSequence(folder.name, folder.bag_path, folder.map_path, folder.cameras_path,
                            dem)

    def file_values(self) -> dict[str, str]:
        """The node parameters that name this sequence's files (map, calibration, DEM)."""
        return {'map_path': str(self.map_path), 'cameras_file': str(self.cameras_path),
                'dem_path': '' if self.dem_path is None else str(self.dem_path)}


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
    fix_cov: np.ndarray | None = None       # (2, 2) x/y covariance of the fix (m^2)
    filtered_cov: np.ndarray | None = None  # (2, 2) x/y covariance of the filtered pose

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

    def nees(self, which: str) -> np.ndarray:
        """``(M,)`` 2-DoF x/y NEES against the truth of the ``'fix'``es (gated frames left out)
        or of the ``'filtered'`` pose (every frame), in frame order."""
        pairs = [(getattr(r, which), getattr(r, f'{which}_cov'), r.truth) for r in self.records]
        pairs = [(p, c, t) for p, c, t in pairs if p is not None and c is not None]
        if not pairs:
            return np.zeros(0)
        err = np.array([[p.x - t.x, p.y - t.y] for p, _, t in pairs])
        return nees_2d(err, np.array([c for _, c, _ in pairs]))

    def summary(self) -> dict[str, Any]:
        """Per-method metrics for the table and the JSON report.

        ``fix`` and ``filtered`` hold the APE statistics (:class:`ErrorStats`) and the NEES
        (``nees_mean``, ``nees_median``, ``nees_inside_95``, ``nees_count``; None without
        covariances, as for VIO alone).
        """
        fixes = error_stats([r.fix_error_m for r in self.records])
        peaks = error_stats([r.peak_error_m for r in self.records])
        filtered = error_stats([r.filtered_error_m for r in self.records])
        ms = np.array([r.ms for r in self.records]) if self.records else np.array([np.nan])
        fix_d, filt_d = fixes.to_dict(), filtered.to_dict()
        for d, which in ((fix_d, 'fix'), (filt_d, 'filtered')):
            n = nees_stats(self.nees(which)).to_dict()
            d.update({'nees_mean': n['nees_mean'], 'nees_median': n['nees_median'],
                      'nees_inside_95': n['inside_95'], 'nees_count': n['count']})
        return {'frames': fixes.frames, 'fixes': fixes.estimates, 'fix': fix_d,
                'peak': peaks.to_dict(), 'filtered': filt_d,
                'ms_per_frame_median': float(np.median(ms)),
                'ms_per_frame_mean': float(np.mean(ms))}

    def fix_stats(self) -> ErrorStats:
        """APE statistics of the gated fixes."""
        return error_stats([r.fix_error_m for r in self.records])


def node_settings_for(seq: EvalSequence, values: dict[str, Any], renderer: str
                      ) -> NodeSettings:
    """The node's settings for ``seq``: the parameter ``values`` (those of a params file) with
    the sequence's map, calibration and DEM and ``renderer``, validated by the node's own
    :func:`~bevrender_ros.params.settings_from_values` (raises ``ConfigError``)."""
    return settings_from_values({**values, **seq.file_values(), 'renderer': renderer})


class AnchoredFrame(NamedTuple):
    """A recorded frame with ground truth, as :func:`anchored_frames` yields it."""

    frame_index: int  # among all frames read (with or without truth)
    frame: Frame
    truth: SE2    # ground-truth ``T_map_base`` at the frame's stamp
    vio: SE2      # VIO pose in ``map``, carried by the correction of the first such frame
    first: bool   # the first frame with truth: where localizers start (at ``truth``)


def anchored_frames(bag: Path, cameras: list[PinholeCamera], truth: PoseBuffer,
                    max_frames: int | None = None) -> Iterator[AnchoredFrame]:
    """The frames of ``bag`` among its first ``max_frames`` that have ground truth, each with
    its truth and its VIO pose put on the map by the correction ``T_map_odom`` that matches the
    truth at the first of them (VIO alone, as the operator's initial pose would start it)."""
    correction: SE2 | None = None
    for i, frame in enumerate(read_frames(bag, RecordingTopics.for_rig(cameras))):
        if max_frames is not None and i >= max_frames:
            return
        gt = truth.lookup(frame.stamp_ns)
        if gt is None:
            continue
        first = correction is None
        if correction is None:
            correction = gt @ frame.odom_pose.inverse()
        yield AnchoredFrame(i, frame, gt, correction @ frame.odom_pose, first)


def evaluate_sequence(seq: EvalSequence, methods: Sequence[str], *,
                      geometry: BevGeometry | None = None,  # of the IPM renderers
                      matcher_config: MatcherConfig | None = None,
                      filter_config: FilterConfig | None = FilterConfig(),
                      model_path: Path | None = None, max_frames: int | None = None,
                      example_every: int = 0, progress: bool = True,
                      geo_map: GeoMap | None = None,
                      node_values: dict[str, Any] | None = None) -> dict[str, MethodRun]:
    """Run the methods over one recording; returns a :class:`MethodRun` per method.

    The initial pose of every method is the ground truth at the first frame with the node's
    default uncertainty :data:`DEFAULT_INITIAL_SIGMAS`, as an operator's initial pose would be;
    afterwards only VIO and the map are used.

    With ``node_values`` (node parameters, as from a params file) each method's localizer is
    built exactly as the node builds it (:func:`~bevrender_ros.pipeline.build_localizer` on
    :func:`node_settings_for`: renderer = the method, model, window, matcher, gates, filter)
    and starts with the parameters' ``initial_pose_sigma``; ``geometry``, ``matcher_config``,
    ``filter_config`` and ``model_path`` are then not used.
    """
    cameras = load_cameras(seq.cameras_path)
    geo_map = geo_map or load_map(seq.map_path)
    truth = read_truth(seq.bag)
    localizers: dict[str, Localizer] = {}
    dem: ElevationModel | None = None
    sigmas = DEFAULT_INITIAL_SIGMAS
    for method in methods:
        if method == 'vio':
            continue
        if node_values is not None:
            settings = node_settings_for(seq, node_values, method)
            localizers[method], _ = build_localizer(settings)
            sigmas = tuple(settings['initial_pose_sigma'])
            continue
        if dem is None and seq.dem_path is not None:
            dem = load_elevation(seq.dem_path, geo_map)  # once, for every method
        renderer = make_renderer(method, cameras, model_path, geometry)
        check = make_check_renderer(matcher_config or MatcherConfig(), renderer, cameras)
        localizers[method] = Localizer(geo_map, renderer, matcher_config, filter_config,
                                       terrain=dem, check_renderer=check)
    runs = {m: MethodRun(m, localizers[m].geometry if m in localizers else None)
            for m in methods}
    cov0 = np.diag(np.square(sigmas))
    frames = tqdm(anchored_frames(seq.bag, cameras, truth, max_frames),
                  desc=f'evaluate {seq.name}', unit='frame', disable=not progress,
                  total=max_frames)
    for i, frame, gt, vio, first in frames:
        if first:
            for loc in localizers.values():
                loc.set_pose(gt, frame.odom_pose, cov0)
        t0 = time.perf_counter()
        images = [decode_any(msg) for msg in frame.images]
        decode_ms = 1e3 * (time.perf_counter() - t0)
        if 'vio' in runs:
            # VIO alone "publishes" its own pose every frame: no gate, no correction.
            runs['vio'].records.append(FrameRecord(frame.stamp_ns, gt, vio, vio, vio, vio, vio,
                                                   float('nan'), 0.0))
        for method, loc in localizers.items():
            t0 = time.perf_counter()
            result = loc.process_images(images, frame.stamp_ns, frame.odom_pose,
                                        tilt=frame.odom_tilt)
            ms = decode_ms + 1e3 * (time.perf_counter() - t0)
            peak = result.match.pose if result.match is not None else None
            fix_cov = None if result.fix_covariance is None else result.fix_covariance[:2, :2]
            runs[method].records.append(FrameRecord(
                frame.stamp_ns, gt, vio, result.prior, result.fix, peak, result.filtered,
                result.score, ms, fix_cov, np.asarray(result.filtered_covariance)[:2, :2]))
            if example_every and i % example_every == 0:
                runs[method].examples.append((images, result))
    return runs
