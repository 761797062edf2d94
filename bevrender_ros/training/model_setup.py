"""The network as training builds it: config -> model, its starting weights, its training view.

Starting weights, in order of precedence: a resumed checkpoint, ``train.init_from`` (another
run's checkpoint or an exported model), else a fresh initialisation with, when
``train.init_output_bias`` is set, the render starting at the mean label colour.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from bevrender_ros.geometry import BevGeometry, PinholeCamera
from bevrender_ros.model.config import BevRenderConfig
from bevrender_ros.model.network import BevRenderNet
from bevrender_ros.training.checkpoints import initial_weights
from bevrender_ros.training.config import ConfigError

#: State-dict prefixes of the ground skip path (weights a model without it does not have).
GROUND_PATH_KEYS = ('render_head.refine.', 'ground.')


def split_model_config(values: dict[str, Any]) -> tuple[BevGeometry, BevRenderConfig]:
    """The ``model`` section -> (geometry, network config); unknown keys name themselves."""
    geo_keys = set(BevGeometry.__dataclass_fields__)
    net_keys = set(BevRenderConfig.__dataclass_fields__)
    unknown = sorted(set(values) - geo_keys - net_keys)
    if unknown:
        raise ConfigError(f'unknown model keys {unknown}; geometry keys {sorted(geo_keys)}, '
                          f'network keys {sorted(net_keys)}')
    geometry = BevGeometry.from_dict({k: v for k, v in values.items() if k in geo_keys})
    net = BevRenderConfig.from_dict({k: v for k, v in values.items() if k in net_keys})
    return geometry, net


def label_mean_rgb(caches: list[Any], every: int = 10) -> list[float]:
    """Mean label colour (RGB in [0, 1]) over every ``every``-th frame of the caches."""
    sums, count = np.zeros(3), 0
    for cache in caches:
        labels = np.asarray(cache.labels[::every], dtype=np.float64)
        sums += labels.reshape(-1, 3).sum(axis=0) / 255.0
        count += labels.shape[0] * labels.shape[1] * labels.shape[2]
    return (sums / max(count, 1)).tolist()


def init_output_bias(model: BevRenderNet, mean_rgb: list[float]) -> None:
    """Start the render at the mean label colour: bias of the last 1x1 conv = logit(mean).

    A fresh render head outputs sigmoid(~0) = mid-grey; the first few hundred CPU steps would
    otherwise go into learning the average colour of the terrain.
    """
    last = model.render_head.upsample3[-1]  # the 1x1 conv to RGB (not the ground path's)
    if not isinstance(last, nn.Conv2d) or last.bias is None or last.bias.numel() != 3:
        return
    p = torch.tensor(mean_rgb, dtype=last.bias.dtype).clamp(0.02, 0.98)
    with torch.no_grad():
        last.bias.copy_(torch.log(p / (1.0 - p)))


def build_model(geometry: BevGeometry, cameras: list[PinholeCamera], net_cfg: BevRenderConfig,
                tc: dict[str, Any], data: Any, ckpt: dict[str, Any] | None,
                say: Callable[[str], None]) -> BevRenderNet:
    """The network with its starting weights, in training mode.

    Args:
        geometry, cameras, net_cfg: what the network is built from.
        tc: the ``train`` section (``init_from``, ``init_output_bias``).
        data: the :class:`~bevrender_ros.training.data.TrainingData` (its training caches give
            the mean label colour).
        ckpt: the checkpoint being resumed (its weights win), or None.
        say: line logger.
    """
    model = BevRenderNet(geometry, cameras, net_cfg)
    if ckpt is not None:
        model.load_state_dict(ckpt['model'])
    elif tc['init_from']:
        weights, init_geometry, init_config, described = initial_weights(tc['init_from'])
        diffs = BevGeometry.from_dict(init_geometry).differences(geometry)
        init_cfg = BevRenderConfig.from_dict(init_config)
        adds_ground = init_cfg.ground_width == 0 and net_cfg.ground_width > 0
        if adds_ground:  # fine-tune a model without the ground path into one with it
            init_cfg = replace(init_cfg, ground_width=net_cfg.ground_width,
                               ground_range_m=net_cfg.ground_range_m)
        if diffs or init_cfg != net_cfg:
            raise ConfigError(f"train.init_from {tc['init_from']}: trained with another model: "
                              f"geometry {diffs}, model_config {init_config}")
        keys = model.load_state_dict(weights, strict=not adds_ground)
        new = [k for k in keys.missing_keys if not k.startswith(GROUND_PATH_KEYS)]
        if new or keys.unexpected_keys:
            raise ConfigError(f"train.init_from {tc['init_from']}: weights do not fit: missing "
                              f"{new}, unexpected {keys.unexpected_keys}")
        say(f'initialised from {described}; fresh optimiser'
            + ('; the ground path starts at zero (the same renders)' if adds_ground else ''))
    elif tc['init_output_bias']:
        val_ids = {id(c) for c in data.val_caches}
        train_caches = [c for c in data.caches if id(c) not in val_ids]
        init_output_bias(model, label_mean_rgb(train_caches))
    model.train()
    return model


class EveryFrameRenders(nn.Module):
    """Training view of a :class:`BevRenderNet` that renders after every recurrent step.

    ``forward(images (B, T, V, 3, H, W), motions (B, T, 3)) -> (B, T, 3, S, S)``: the node's
    recurrent loop (warp, encoder step, render per frame), with the state detached between
    frames (truncated back-propagation, like the history under ``no_grad`` in
    ``BevRenderNet.forward``) so that every frame's render is supervised for the cost of one
    encoder pass each (``sample.supervise: all``).
    """

    def __init__(self, net: BevRenderNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, images: torch.Tensor, motions: torch.Tensor) -> torch.Tensor:
        state = self.net.init_state(images.shape[0])
        renders = []
        for t in range(images.shape[1]):
            state = self.net.step(images[:, t], (state[0].detach(), state[1].detach(),
                                                 state[2]), motions[:, t])
            renders.append(self.net.render(state))
        return torch.stack(renders, dim=1)
