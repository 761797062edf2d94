"""The encoder layer: temporal self-attention, then spatial cross-attention (DAT-style block).

::

    x = Q                                            # (B, C, l, w) learned BEV query
    x = x + LPU_t(x)
    kv = prev + (1 - valid) * x                      # no history -> the query (paper: B_-1 = Q)
    x = x + DP(TSA(LN_tq(x), LN_tkv(kv)))
    x = x + DP(MLP_t(LN_tm(x)))
    x = x + LPU_s(x)
    x = x + DP(SCA(LN_sq(x), camera features))
    x = x + DP(MLP_s(LN_sm(x)))

Each pre-norm site has its own LayerNorm (the reference shared one by all four) and each branch
its own drop path (off by default). ``prev`` is premultiplied by ``valid`` (the warp guarantees
it), so cells that came from outside the previous grid, and every cell of the first frame, see
the current query instead.
"""

from __future__ import annotations

from torch import nn, Tensor

from bevrender_ros.geometry import BevGeometry
from bevrender_ros.model.config import BevRenderConfig
from bevrender_ros.model.layers import ChannelLayerNorm, ConvMlp, DropPath, LocalPerception
from bevrender_ros.model.projection import ReferenceProjection
from bevrender_ros.model.spatial import GlobalSpatialAttention, LocalSpatialAttention
from bevrender_ros.model.temporal import GlobalTemporalAttention, LocalTemporalAttention


class EncoderLayer(nn.Module):
    """One BEVRender encoder layer (the paper uses exactly one)."""

    def __init__(self, geometry: BevGeometry, projection: ReferenceProjection,
                 config: BevRenderConfig) -> None:
        super().__init__()
        c, heads = config.embed_dim, config.num_heads
        cells = (geometry.cells_l, geometry.cells_w, geometry.cells_h)
        self.lpu_tsa = LocalPerception(c)
        self.norm_tsa_q = ChannelLayerNorm(c)
        self.norm_tsa_kv = ChannelLayerNorm(c)
        self.norm_mlp_tsa = ChannelLayerNorm(c)
        self.mlp_tsa = ConvMlp(c, config.mlp_ratio)
        self.lpu_sca = LocalPerception(c)
        self.norm_sca_q = ChannelLayerNorm(c)
        self.norm_mlp_sca = ChannelLayerNorm(c)
        self.mlp_sca = ConvMlp(c, config.mlp_ratio)
        if config.attention == 'global':
            self.tsa: nn.Module = GlobalTemporalAttention(c, heads, cells[0], cells[1],
                                                          config.tsa_offset_range)
            self.sca: nn.Module = GlobalSpatialAttention(c, heads, cells, projection,
                                                         config.sca_offset_range)
        else:
            self.tsa = LocalTemporalAttention(c, heads, cells[0], cells[1],
                                              config.tsa_offset_range, config.tsa_points)
            self.sca = LocalSpatialAttention(c, heads, cells, projection,
                                             config.sca_offset_range, config.sca_points)
        self.drop_tsa = DropPath(config.drop_path)
        self.drop_mlp_tsa = DropPath(config.drop_path)
        self.drop_sca = DropPath(config.drop_path)
        self.drop_mlp_sca = DropPath(config.drop_path)

    def forward(self, query: Tensor, prev: Tensor, prev_valid: Tensor, feats: Tensor) -> Tensor:
        """Encode one frame.

        Args:
            query: ``(B, C, l, w)`` BEV query.
            prev: ``(B, C, l, w)`` previous BEV state warped into this frame (premultiplied).
            prev_valid: ``(B, 1, l, w)`` its validity in [0, 1].
            feats: ``(B, V, C, Hf, Wf)`` camera features.

        Returns:
            ``(B, C, l, w)`` the new BEV state.
        """
        x = query + self.lpu_tsa(query)
        kv = prev + (1.0 - prev_valid) * x
        x = x + self.drop_tsa(self.tsa(self.norm_tsa_q(x), self.norm_tsa_kv(kv)))
        x = x + self.drop_mlp_tsa(self.mlp_tsa(self.norm_mlp_tsa(x)))
        x = x + self.lpu_sca(x)
        x = x + self.drop_sca(self.sca(self.norm_sca_q(x), feats))
        return x + self.drop_mlp_sca(self.mlp_sca(self.norm_mlp_sca(x)))
