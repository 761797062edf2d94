"""The cases that ``bench/bench_pipeline.py`` times: renderers with stage timers, the paper's
naive window, and one :class:`Case` per renderer / cameras / search size (see that script's
docstring for what each case measures)."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
import time
from typing import Any, Callable, Sequence

import numpy as np

from bevrender_ros.geometry import BevGeometry, PinholeCamera, SE2
from bevrender_ros.localizer import Localizer
from bevrender_ros.maps import GeoMap
from bevrender_ros.params import (NETWORK_MATCHING, NodeSettings,
                                  settings_from_values)
from bevrender_ros.pipeline import localizer_from_parts
from bevrender_ros.registration import MapMatcher
from bevrender_ros.renderers import make_renderer
from bevrender_ros.terrain import load_elevation
from bevrender_ros.world_folder import WorldFolder

#: Frames of the paper's window: 5 history frames + the current one.
NAIVE_WINDOW = 6
#: How far ahead of the truth the unconfirmed case starts (m): the kidnapped robot's 80 m.
KIDNAPPED_OFFSET_M = 80.0
#: Camera subsets (indices into the 3-camera rig left, front, right) for the scaling cases.
CAMERA_SUBSETS = {1: (1,), 2: (0, 1), 3: (0, 1, 2)}


# --- renderers with stage timers ----------------------------------------------------------------
class TimedModelRenderer:
    """A :class:`~bevrender_ros.model.renderer.ModelRenderer` whose ``render`` also records
    its sub-stages (ms) in :attr:`last`: ``preprocess`` (resize + normalise the views) and
    ``network`` (one recurrent step + render head, tensor out).

    The calls are those of ``ModelRenderer.render``: ``prepare_images``, ``render_tensor``,
    ``_to_numpy``.
    """

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.name = inner.name
        self.geometry = inner.geometry
        self.last: dict[str, float] = {}

    def reset(self) -> None:
        """Forget the recurrent state."""
        self.inner.reset()

    def render(self, images: list[np.ndarray], odom_pose: SE2 | None = None,
               stamp_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Render one frame; see ``ModelRenderer.render``."""
        from bevrender_ros.model.preprocess import prepare_images
        inner = self.inner
        if len(images) != inner.num_views:
            raise ValueError(f'model takes {inner.num_views} camera images, got {len(images)}')
        t0 = time.perf_counter()
        x = prepare_images(images, inner.input_size[0], inner.input_size[1], inner.num_views)
        t1 = time.perf_counter()
        out = inner.render_tensor(x, odom_pose, stamp_ns)
        t2 = time.perf_counter()
        self.last = {'preprocess': 1e3 * (t1 - t0), 'network': 1e3 * (t2 - t1)}
        return inner._to_numpy(out)


class NaiveWindowRenderer:
    """The paper's formulation: every frame, run the whole window from an empty state.

    Keeps the last ``window`` preprocessed frames (``(1, V, 3, H, W)`` tensors) and their VIO
    poses; per frame: preprocess the new views once, then ``init_state``, ``window`` network
    steps with the relative motions between consecutive window frames, and the render head.

    Args:
        module: the network (``init_state``, ``step``, ``render``), e.g. a TorchScript module.
        geometry: its BEV geometry; input_size: ``(width, height)`` per view (px);
        num_views: cameras per frame; window: frames per window (6 = 5 history + current).
    """

    name = 'naive-window'

    def __init__(self, module: Any, geometry: BevGeometry, input_size: tuple[int, int],
                 num_views: int, window: int = NAIVE_WINDOW) -> None:
        self.module = module
        self.geometry = geometry
        self.input_size = input_size
        self.num_views = num_views
        self.window: deque[tuple[Any, SE2 | None]] = deque(maxlen=window)
        self.last: dict[str, float] = {}

    def reset(self) -> None:
        """Empty the window."""
        self.window.clear()

    def render(self, images: list[np.ndarray], odom_pose: SE2 | None = None,
               stamp_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Recompute the window ending at this frame; returns the BEV and its validity."""
        import torch
        from bevrender_ros.model.preprocess import prepare_images
        from bevrender_ros.model.renderer import ModelRenderer
        t0 = time.perf_counter()
        x = prepare_images(images, self.input_size[0], self.input_size[1], self.num_views)
        self.window.append((x, odom_pose))
        t1 = time.perf_counter()
        with torch.inference_mode():
            state = self.module.init_state(1)
            prev: SE2 | None = None
            for xi, pose in self.window:
                rel = (0.0, 0.0, 0.0) if prev is None or pose is None else \
                    prev.between(pose).as_tuple()
                state = self.module.step(xi, state, torch.tensor([rel], dtype=torch.float32))
                prev = pose
            out = self.module.render(state)
        t2 = time.perf_counter()
        self.last = {'preprocess': 1e3 * (t1 - t0), 'network': 1e3 * (t2 - t1),
                     'window_frames': float(len(self.window))}
        return ModelRenderer._to_numpy(out)


# --- cases --------------------------------------------------------------------------------------
@dataclass
class Case:
    """One timed configuration: a localizer (or the bare matcher) and its samples (ms)."""

    name: str
    renderer: str
    cameras: tuple[int, ...]
    search_m: float
    weights: str
    localizer: Localizer | None = None
    matcher: MapMatcher | None = None
    #: Where the case's initial pose lies: this far ahead of the truth along its heading (m;
    #: 0: at the truth). 80 m keeps the estimate unconfirmed (a kidnapped start).
    start_offset_m: float = 0.0
    samples: dict[str, list[float]] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def add(self, timings: dict[str, float]) -> None:
        """Record one frame's stage timings (ms)."""
        for key, value in timings.items():
            self.samples.setdefault(key, []).append(float(value))

    def summary(self) -> dict[str, Any]:
        """JSON row: the case and, per stage, the median and p95 (ms) of the timed frames."""
        stages = {k: {'median_ms': float(np.median(v)), 'p95_ms': float(np.percentile(v, 95)),
                      'min_ms': float(np.min(v)), 'n': len(v)}
                  for k, v in self.samples.items() if v}
        return {'name': self.name, 'renderer': self.renderer, 'cameras': len(self.cameras),
                'camera_indices': list(self.cameras), 'search_m': self.search_m,
                'weights': self.weights, 'stages': stages, **self.extra}


def node_settings(world: Path, search_m: float, renderer: str = 'ipm',
                  model: Path | None = None, **overrides: Any) -> NodeSettings:
    """The node's default settings for ``world`` with a renderer, search size and overrides."""
    values: dict[str, Any] = {'map_path': str(WorldFolder(world).map_path),
                              'cameras_file': str(WorldFolder(world).cameras_path),
                              'search_m': float(search_m), 'renderer': renderer, **overrides}
    if model is not None:
        values['model_path'] = str(model)
    return settings_from_values(values)


def _untrained_module(cameras: Sequence[PinholeCamera], meta: dict[str, Any] | None) -> tuple[
        Any, BevGeometry, tuple[int, int]]:
    """A TorchScript network with random weights (timing only) of the model's configuration
    (``meta``: export metadata) or the defaults; returns module, geometry, input size."""
    import torch
    from bevrender_ros.model import BevRenderConfig, BevRenderNet
    from bevrender_ros.model.export import script_model
    torch.manual_seed(0)
    geometry = BevGeometry.from_dict(meta['geometry']) if meta else BevGeometry()
    config = BevRenderConfig.from_dict(meta['model_config']) if meta else BevRenderConfig()
    net = BevRenderNet(geometry, list(cameras), config).eval()
    return script_model(net), geometry, (config.input_width, config.input_height)


def build_cases(world: Path, cameras: list[PinholeCamera], geo_map: GeoMap,
                model: Path | None, quick: bool, network: bool,
                log: Callable[[str], None], params: dict[str, Any] | None = None) -> list[Case]:
    """Every case of the run (see the module docstring), with its own localizer; ``params``:
    node parameters given to every case's settings."""
    cases: list[Case] = []
    searches = (200.0,) if quick else (100.0, 200.0, 400.0)

    # The world's DEM, as the node would be given it: IPM projects onto the terrain per frame.
    dem_file = WorldFolder(world).dem_path
    dem = load_elevation(dem_file, geo_map) if dem_file.is_file() else None

    def localizer(bev_renderer: Any, search_m: float, overlap: bool = True,
                  **overrides: Any) -> Localizer:
        return localizer_from_parts(node_settings(world, search_m, **{**(params or {}),
                                                                      **overrides}),
                                    geo_map, bev_renderer, overlap_search=overlap, terrain=dem,
                                    cameras=cameras)

    ipm_geometry = BevGeometry()
    for search in (100.0, 200.0) if quick else (100.0, 200.0, 400.0):
        cases.append(Case(f'ipm 3cam {search:.0f}m', 'ipm', CAMERA_SUBSETS[3], search, '-',
                          localizer(make_renderer('ipm', cameras, geometry=ipm_geometry),
                                    search)))
    for k in (1, 2):
        rig = [cameras[i] for i in CAMERA_SUBSETS[k]]
        cases.append(Case(f'ipm {k}cam 200m', 'ipm', CAMERA_SUBSETS[k], 200.0, '-',
                          localizer(make_renderer('ipm', rig, geometry=ipm_geometry), 200.0)))
    if not quick:
        # Before/after of the overlapped map search, side by side in the same run.
        cases.append(Case('ipm 3cam 200m serial', 'ipm', CAMERA_SUBSETS[3], 200.0, '-',
                          localizer(make_renderer('ipm', cameras, geometry=ipm_geometry),
                                    200.0, overlap=False)))
    if not network:
        return cases
    from bevrender_ros.model.renderer import ModelRenderer
    meta: dict[str, Any] | None = None
    if model is not None:
        log(f'loading model {model}')
        loaded = ModelRenderer.load(model, cameras)
        meta, weights = loaded.metadata, 'trained'

        def full_rig() -> Any:
            return ModelRenderer.load(model, cameras)
    else:
        log('no model: an untrained network of the default configuration stands in (timing)')
        module, geometry, size = _untrained_module(cameras, None)
        weights = 'untrained'

        def full_rig() -> Any:
            return ModelRenderer(module, geometry, size, len(cameras))
    for search in searches:
        cases.append(Case(f'bevrender 3cam {search:.0f}m', 'bevrender', CAMERA_SUBSETS[3],
                          search, weights, localizer(TimedModelRenderer(full_rig()), search)))
    cases.append(Case('bevrender 3cam 200m fused', 'bevrender', CAMERA_SUBSETS[3], 200.0,
                      weights, localizer(TimedModelRenderer(full_rig()), 200.0,
                                         **NETWORK_MATCHING)))
    # What config/localizer.yaml runs: the network's own defaults, its fused fixes
    # cross-checked by an IPM render of the frame (NETWORK_CROSS_CHECK).
    cases.append(Case('bevrender 3cam 200m checked', 'bevrender', CAMERA_SUBSETS[3],
                      200.0, weights, localizer(TimedModelRenderer(full_rig()), 200.0,
                                                renderer='bevrender')))
    # The same, started 80 m off: the estimate stays unconfirmed, so on every frame whose
    # network peak is no fix its IPM view also searches on its own (matcher.cross_check_finds),
    # what the node pays until fixes confirm a start.
    cases.append(Case('bevrender 3cam 200m unconfirmed', 'bevrender', CAMERA_SUBSETS[3],
                      200.0, weights, localizer(TimedModelRenderer(full_rig()), 200.0,
                                                renderer='bevrender'),
                      start_offset_m=KIDNAPPED_OFFSET_M))
    if not quick:
        cases.append(Case('bevrender 3cam 200m serial', 'bevrender', CAMERA_SUBSETS[3], 200.0,
                          weights, localizer(TimedModelRenderer(full_rig()), 200.0,
                                             overlap=False)))
        for k in (1, 2):
            rig = [cameras[i] for i in CAMERA_SUBSETS[k]]
            log(f'scripting an untrained {k}-camera network (timing only)')
            module, geometry, size = _untrained_module(rig, meta)
            cases.append(Case(f'bevrender {k}cam 200m', 'bevrender', CAMERA_SUBSETS[k], 200.0,
                              'untrained', localizer(TimedModelRenderer(
                                  ModelRenderer(module, geometry, size, k)), 200.0)))
    inner = full_rig()
    cases.append(Case(f'naive-window x{NAIVE_WINDOW} 200m', 'naive-window', CAMERA_SUBSETS[3],
                      200.0, weights, localizer(NaiveWindowRenderer(
                          inner.module, inner.geometry, inner.input_size, inner.num_views),
                          200.0)))
    return cases


def make_matcher_case(world: Path, geo_map: GeoMap, geometry: BevGeometry, source: str) -> Case:
    s = node_settings(world, 200.0)
    return Case('matcher-only 200m', 'matcher', (), 200.0, '-',
                matcher=MapMatcher(geo_map, s.matcher, geometry), extra={'bev_from': source})
