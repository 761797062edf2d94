"""The BEV renderers by name: what ``renderer:`` (node) and ``--method`` (evaluate) select."""

from __future__ import annotations

from pathlib import Path

from bevrender_ros.errors import ConfigError
from bevrender_ros.geometry import BevGeometry, PinholeCamera
from bevrender_ros.ipm import AccumulatingIpm, IpmRenderer
from bevrender_ros.localizer import BevRenderer
from bevrender_ros.matcher_config import MatcherConfig

#: Renderer names.
RENDERERS = ('bevrender', 'ipm', 'ipm-accum')
#: Defaults of the rolling window, the one source for the node's ``window_frames`` and
#: ``window_seconds`` parameters (:mod:`bevrender_ros.params`), ``bevrender evaluate`` and the
#: renderers' own defaults: frames fused by ``ipm-accum``, and the longest gap between frames
#: (s) over which the network keeps its recurrent state.
WINDOW_FRAMES = 10
WINDOW_SECONDS = 5.0


def make_renderer(method: str, cameras: list[PinholeCamera], model_path: Path | None = None,
                  geometry: BevGeometry | None = None, accumulate_frames: int = WINDOW_FRAMES,
                  window_seconds: float = WINDOW_SECONDS) -> BevRenderer:
    """The BEV renderer behind a name.

    Args:
        method: one of :data:`RENDERERS`.
        cameras: the rig, in image order.
        model_path: exported TorchScript model (``bevrender``); its metadata carries the
            geometry, and its cameras must match ``cameras``.
        geometry: output raster of the IPM renderers (default: :class:`BevGeometry` defaults,
            224 px at 0.229 m/px like the network's render).
        accumulate_frames: frames fused by ``ipm-accum`` (the node's ``window_frames``).
        window_seconds: a longer gap between frames resets the network's state (``bevrender``;
            the node's ``window_seconds``).
    """
    geometry = geometry or BevGeometry()
    if method == 'ipm':
        return IpmRenderer(geometry, cameras)
    if method == 'ipm-accum':
        return AccumulatingIpm(IpmRenderer(geometry, cameras), frames=accumulate_frames)
    if method == 'bevrender':
        from bevrender_ros.model.renderer import ModelRenderer  # torch only when needed
        if model_path is None:
            raise ConfigError('method bevrender needs --model PATH (an exported TorchScript file)')
        return ModelRenderer.load(model_path, cameras, window_seconds=window_seconds)
    raise ValueError(f'unknown method {method!r}; expected one of {", ".join(RENDERERS)}')


def make_check_renderer(config: MatcherConfig, renderer: BevRenderer,
                        cameras: list[PinholeCamera] | None) -> IpmRenderer | None:
    """The cross-check's own renderer for ``config.cross_check_cue`` ``'ipm'``: an IPM
    projection of the frame at ``renderer``'s geometry (made whatever ``cross_check_m`` is, so
    that the live parameter can switch the cross-check on); None for ``'render'``.

    Raises:
        ValueError: ``'ipm'`` without the rig (``cameras``).
    """
    if config.cross_check_cue != 'ipm':
        return None
    if cameras is None:
        raise ValueError("cross_check_cue 'ipm' needs the camera rig")
    return IpmRenderer(renderer.geometry, cameras)
