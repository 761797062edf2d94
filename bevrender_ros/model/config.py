"""Hyper-parameters of the BEVRender network (:class:`BevRenderConfig`).

The defaults are the paper's settings (embedding C = 64, 2 heads, MLP expansion 4, one encoder
layer, the Table I render head at width 64) with the reference code's bugs fixed. The BEV grid
itself (28 x 28 x 5 cells, cell size, height slices, render size) is *not* here: it is the one
:class:`bevrender_ros.geometry.BevGeometry` of the package, passed to the network next to the
cameras. The config travels inside the exported model's metadata (``to_dict`` / ``from_dict``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

ATTENTION_VARIANTS = ('global', 'local')


@dataclass(frozen=True)
class BevRenderConfig:
    """Network hyper-parameters; units are stated per field.

    Attributes:
        embed_dim: channels C of the BEV query, the BEV state and the camera features.
        num_heads: attention heads of both attentions (C must be divisible by it).
        mlp_ratio: hidden expansion of the two conv MLPs of the encoder layer.
        attention: ``'global'`` (the reference's DAT-style attention: every BEV query attends to
            all deformed samples of a view / of the previous BEV) or ``'local'`` (BEVFormer-style:
            each BEV query attends only to a few learned samples around its own pillar's
            projections / around its own cell of the previous BEV). Selects both attentions.
        input_width, input_height: per-view network input size in pixels (images are resized to
            it; the cameras are scaled to it for the static projection).
        backbone_dims: output channels of the three stride-2 convs of the patch projection; the
            last one must equal ``embed_dim``.
        tsa_offset_range: max |offset| of the temporal samples, in BEV cells (tanh-bounded).
        sca_offset_range: max |offset| of the spatial samples, in camera-feature cells (1 cell =
            8 input pixels), the same in u and v (the reference's range was anisotropic).
        tsa_points: samples per BEV query in the local temporal attention.
        sca_points: samples per 3D reference point in the local spatial attention (2, with 5
            slices: 10 per query and view, like BEVFormer's 4 anchors x 2 points).
        min_depth_m: reference points closer than this along a camera's optical axis (m) are
            invalid for that camera (also catches points behind it).
        render_width: base width of the render head (64 in the paper; the reference crashes for
            anything else). Smaller values are for tests only.
        render_inner_relu: ReLU after every conv + BN of the render head's blocks. The reference
            has a ReLU only at the end of each block, which makes the 4 stacked convs one linear
            map; ``True`` (default) costs no parameters and makes the depth count.
        drop_path: stochastic-depth rate of each residual branch (0 = off, the default; the
            reference's 0.2 on one layer drops the whole camera branch for 20 % of samples).
        backprop_history: ``forward`` back-propagates through all frames of the window instead
            of running the history frames under ``no_grad`` (BEVFormer's default).
        ground_width: channels of the ground skip path
            (:class:`~bevrender_ros.model.ground.GroundProjection`: the current views projected
            onto the ground at full render resolution refine the render); 0 = no such path
            (the paper, and every model before it).
        ground_range_m: ground points farther than this from a camera are left out of the
            ground projection (m).
    """

    embed_dim: int = 64
    num_heads: int = 2
    mlp_ratio: int = 4
    attention: str = 'global'
    input_width: int = 224
    input_height: int = 224
    backbone_dims: tuple[int, int, int] = (32, 32, 64)
    tsa_offset_range: float = 2.0
    sca_offset_range: float = 2.0
    tsa_points: int = 4
    sca_points: int = 2
    min_depth_m: float = 0.1
    render_width: int = 64
    render_inner_relu: bool = True
    drop_path: float = 0.0
    backprop_history: bool = False
    ground_width: int = 0
    ground_range_m: float = 30.0

    def __post_init__(self) -> None:
        if self.attention not in ATTENTION_VARIANTS:
            raise ValueError(f'BevRenderConfig.attention must be one of {ATTENTION_VARIANTS}, '
                             f'got {self.attention!r}')
        for name in ('embed_dim', 'num_heads', 'mlp_ratio', 'input_width', 'input_height',
                     'tsa_points', 'sca_points', 'render_width'):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f'BevRenderConfig.{name} must be positive, '
                                 f'got {getattr(self, name)}')
        if self.embed_dim % self.num_heads:
            raise ValueError(f'embed_dim {self.embed_dim} is not divisible by num_heads '
                             f'{self.num_heads}')
        if len(self.backbone_dims) != 3 or int(self.backbone_dims[-1]) != self.embed_dim:
            raise ValueError(f'backbone_dims must be 3 widths ending in embed_dim '
                             f'{self.embed_dim}, got {self.backbone_dims}')
        if self.render_width % 8:
            raise ValueError(f'render_width must be a multiple of 8, got {self.render_width}')
        if not 0.0 <= self.drop_path < 1.0:
            raise ValueError(f'drop_path must be in [0, 1), got {self.drop_path}')
        if int(self.ground_width) < 0:
            raise ValueError(f'ground_width must be >= 0, got {self.ground_width}')
        for name in ('tsa_offset_range', 'sca_offset_range', 'min_depth_m', 'ground_range_m'):
            if not float(getattr(self, name)) >= 0.0:
                raise ValueError(f'BevRenderConfig.{name} must be >= 0')

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (JSON friendly)."""
        values = asdict(self)
        values['backbone_dims'] = list(self.backbone_dims)
        return values

    @staticmethod
    def from_dict(values: dict[str, Any]) -> BevRenderConfig:
        """Build from :meth:`to_dict` output; unknown keys raise ``ValueError`` naming them."""
        known = {f.name for f in fields(BevRenderConfig)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f'unknown BevRenderConfig keys {unknown}')
        kwargs = dict(values)
        if 'backbone_dims' in kwargs:
            kwargs['backbone_dims'] = tuple(int(v) for v in kwargs['backbone_dims'])
        return BevRenderConfig(**kwargs)
