"""``ModelRenderer``: the exported network as a :class:`bevrender_ros.localizer.BevRenderer`.

Per frame (``render(images, odom_pose)``): resize + normalise the views
(:func:`~bevrender_ros.model.preprocess.prepare_images`), one recurrent ``step`` with the
relative motion ``T_prev_cur = prev_odom.between(odom)`` from VIO, then ``render``; all under
``torch.inference_mode``. Cost: one encoder pass + one render head pass per frame.

Window semantics (how the state respects the node's ``window_frames`` / ``window_seconds``):
the state is recurrent and never re-formed (re-running 5 history frames per frame would cost
6 encoder passes). It is *reset* (emptied) when

* ``reset()`` is called (initial pose, backward time jump), or
* the gap to the previous frame exceeds ``window_seconds`` (when stamps are given), or
* the vehicle moved farther than the BEV grid since the previous frame (nothing could carry
  over; the warp would empty the state anyway).

Frames older than the window are not removed from a recurrent state; instead the network is
trained for this use: half of the training samples (``history_mode: mixed``,
:mod:`bevrender_ros.training.dataset`) use the ``history`` frames just before the current one,
i.e. the node's one-step-per-frame cadence, the other half the paper's 5 random frames in 5 s.
Each step recomputes every cell from the query, the warped previous state and the cameras, so
the influence of a frame decays with the steps after it; validation during training runs this
exact recurrent loop over whole held-out sequences (:mod:`bevrender_ros.training.validate`).

Validity of the render: the warped state's validity (``state[1]``, (1, 1, l, w)) after a step is
all ones (every cell is an encoder output), and the render head is fully convolutional over the
whole grid, so the returned mask is all True. The parts of the render the cameras never see are
still the network's best guess (it is trained against the full label), and the NCC matcher
weighs every pixel; a mask from the projection coverage would drop the sides of the 51.3 m
render that the network learns from context and history.

Threads: ``torch.set_num_threads(threads)`` once at load, default 1. On the 2-core target the
localizer prepares the map side of the search in a second thread while the network runs, and
the node's executor needs CPU too: with one torch thread the whole path took 52-53 ms per
frame, with two 62 ms (``bench/bench_pipeline.py``, 2026-12-14); the network alone is barely
faster on two passive-waiting threads than on one (36.5 vs 40 ms: its ops are small).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from bevrender_ros.geometry import BevGeometry, PinholeCamera, SE2
from bevrender_ros.model.export import load_exported, ModelLoadError
from bevrender_ros.model.preprocess import normalize_tensor, prepare_images
from bevrender_ros.renderers import WINDOW_SECONDS


class ModelRenderer:
    """The BEVRender network behind the renderer protocol.

    Args:
        module: anything with ``init_state(batch)``, ``step(images, state, motion)`` and
            ``render(state)`` (a loaded TorchScript module or a :class:`BevRenderNet`).
        geometry: the BEV geometry of the model (its render is ``render_size`` px at
            ``map_resolution`` m/px).
        input_size: network input ``(width, height)`` per view (pixels).
        num_views: cameras expected per frame.
        window_seconds: a larger gap between frames resets the state (s).
        threads: torch intra-op threads (None: leave as is).
        metadata: the export metadata (kept for reports).
    """

    name = 'bevrender'
    #: The network renders on the ground it learned; DEM terrain points are not an input.
    uses_ground = False

    def __init__(self, module: Any, geometry: BevGeometry, input_size: tuple[int, int],
                 num_views: int, window_seconds: float = WINDOW_SECONDS, threads: int | None = 1,
                 metadata: dict[str, Any] | None = None) -> None:
        self.module = module
        self.geometry = geometry
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.num_views = int(num_views)
        self.window_seconds = float(window_seconds)
        self.metadata = dict(metadata or {})
        if threads is not None:
            torch.set_num_threads(int(threads))
        length, width = geometry.grid_extent_m
        self._max_jump_m = math.hypot(length, width)
        self._state: Any = None
        self._prev_pose: SE2 | None = None
        self._prev_stamp_ns: int | None = None
        self.steps_since_reset = 0

    @staticmethod
    def load(path: str | Path, cameras: Sequence[PinholeCamera] | None = None,
             expected_geometry: BevGeometry | None = None, threads: int | None = 1,
             window_seconds: float = WINDOW_SECONDS) -> ModelRenderer:
        """Load an exported model (:func:`bevrender_ros.model.export.load_exported`).

        Args:
            path: the TorchScript file.
            cameras: the running rig, in image order; a model exported for another rig raises
                :class:`ModelLoadError` naming the field (names/order, size, K, T_base_cam).
            expected_geometry: if given, the model's geometry must equal it (field named).
            threads: torch threads; window_seconds: see the class.

        The BEV geometry comes from the model's metadata: :attr:`geometry`.
        """
        module, meta = load_exported(path, expected_geometry, cameras)
        try:
            geometry = BevGeometry.from_dict(meta['geometry'])
            inp = meta['input']
            size = (int(inp['width']), int(inp['height']))
            views = int(inp['views'])
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelLoadError(f'{path}: incomplete metadata ({exc})') from None
        if cameras is not None and len(cameras) != views:
            raise ModelLoadError(f'{path}: model takes {views} views, rig has {len(cameras)}')
        renderer = ModelRenderer(module, geometry, size, views, window_seconds, threads, meta)
        renderer.warm_up()
        return renderer

    def warm_up(self, calls: int = 3) -> None:
        """Run a few dummy frames: TorchScript's first calls are several times slower (profiling
        and optimisation passes), which at start-up would drop live frames."""
        w, h = self.input_size
        blank = torch.zeros(1, self.num_views, 3, h, w)
        for _ in range(calls):
            self.render_tensor(blank, None)
        self.reset()

    def reset(self) -> None:
        """Forget the recurrent state (initial pose, time jump)."""
        self._state = None
        self._prev_pose = None
        self._prev_stamp_ns = None
        self.steps_since_reset = 0

    def _motion(self, odom_pose: SE2 | None, stamp_ns: int | None) -> torch.Tensor:
        """``(1, 3)`` motion since the last frame; resets the state when it cannot carry over."""
        if self._state is not None:
            gap_too_long = (stamp_ns is not None and self._prev_stamp_ns is not None
                            and not 0 < (stamp_ns - self._prev_stamp_ns) * 1e-9
                            <= self.window_seconds)
            no_pose = odom_pose is None or self._prev_pose is None
            if gap_too_long or no_pose:
                self.reset()
        motion = (0.0, 0.0, 0.0)
        if self._state is not None and odom_pose is not None and self._prev_pose is not None:
            rel = self._prev_pose.between(odom_pose)
            if math.hypot(rel.x, rel.y) > self._max_jump_m:
                self.reset()
            else:
                motion = rel.as_tuple()
        self._prev_pose = odom_pose
        self._prev_stamp_ns = stamp_ns
        return torch.tensor([motion], dtype=torch.float32)

    def render_tensor(self, images: torch.Tensor, odom_pose: SE2 | None,
                      stamp_ns: int | None = None) -> torch.Tensor:
        """One recurrent step on normalised ``(1, V, 3, H, W)`` views -> ``(1, 3, S, S)``, 0..1."""
        with torch.inference_mode():
            motion = self._motion(odom_pose, stamp_ns)
            if self._state is None:
                self._state = self.module.init_state(1)
            self._state = self.module.step(images, self._state, motion)
            self.steps_since_reset += 1
            return self.module.render(self._state)

    def render(self, images: list[np.ndarray], odom_pose: SE2 | None = None,
               stamp_ns: int | None = None, ground: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Render the BEV of one frame.

        Args:
            images: one ``(H, W, 3)`` uint8 RGB image per camera, in rig order (any size: they
                are resized to the network input).
            odom_pose: ``T_odom_base`` (VIO) at the frame; None resets the history.
            stamp_ns: the frame stamp (optional): a gap over ``window_seconds`` or a backward
                jump resets the history.
            ground: not used (:attr:`uses_ground` is False); part of the renderer interface.

        Returns:
            ``bev`` ``(S, S, 3)`` uint8 heading-up RGB and ``valid`` ``(S, S)`` bool (all True;
            see the module docstring).
        """
        if len(images) != self.num_views:
            raise ValueError(f'model takes {self.num_views} camera images, got {len(images)}')
        x = prepare_images(images, self.input_size[0], self.input_size[1], self.num_views)
        return self._to_numpy(self.render_tensor(x, odom_pose, stamp_ns))

    def render_prepared(self, views: np.ndarray, odom_pose: SE2 | None,
                        stamp_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Like :meth:`render` for ``(V, H, W, 3)`` uint8 views already at the input size."""
        # A copy: cached views are read-only memory maps, which torch refuses to wrap.
        x = normalize_tensor(torch.from_numpy(np.array(views, dtype=np.uint8))
                             .permute(0, 3, 1, 2)).unsqueeze(0)
        return self._to_numpy(self.render_tensor(x, odom_pose, stamp_ns))

    @staticmethod
    def _to_numpy(out: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        bev = (out[0].clamp(0.0, 1.0) * 255.0 + 0.5).to(torch.uint8).permute(1, 2, 0).numpy()
        return np.ascontiguousarray(bev), np.ones(bev.shape[:2], dtype=bool)
